"""The Collision-Obstacle Avoidance Component stub on the TMote (listing A.1.1, ``coac.c``).

The COAC of §2.2 (Fig. 2.9) fuses the two policies: with no reserved disc touching
ours the APF drives; otherwise the GRP does, vetoed (HALT) by the IR sensors on the
side it turns to. On the TMote it is a *stub* (§4.1.2): it keeps the localisation
tables, talks to PSoC_APF and PSoC_GRP over I2C and combines their answers.

========================  ====================================================
C (A.1.1)                 here
========================  ====================================================
``robot_information``...  :class:`CoacMemory` (the component's statics)
``CAC_initParam``         :meth:`CoacBase.COAC_initParam`
``CAC_resetParam``        :meth:`CoacBase.COAC_resetParam` (internal)
``add_to_buff``           :func:`add_to_buff` (MSP430 little-endian -> wire order)
``i2cSend``/``i2cReceive``  the bus's ``write``/``read`` processes
``CAC_robPositionInt``    :meth:`CoacBase.COAC_robPositionInt`
``CAC_setGoalInt``        :meth:`CoacBase.COAC_setGoalInt` (process)
``CAC_start``             :meth:`CoacStub.COAC_start` (process)
the final ``switch``      :func:`decide`
========================  ====================================================

Operations that touch the bus are processes (:mod:`rain_twin.sim.contiki`):
``command = yield from rec.COAC_start()``, ``yield from rec.COAC_setGoalInt(...)``; the
others are plain calls. The C's out-pointers (``COAC_start(&command)``,
``COAC_robotIdentification(&bot)``) become return values.

Alternatives on the same ``icoac`` interface, for dynamic rebinding (Fig. 3.6):
:class:`CoacApfOnly` (the APF state only, no GRP) and :class:`CoacGrpObstacle` (the
§2.2 GRP with obstacle guards: IR contacts become virtual agents for the GRP). All
variants of one robot share one :class:`CoacMemory`, so a rebind keeps the goal and
the localisation tables (a rebinding in CRTK replaces code, and the component data a
rebinding must hand over are here in one place).

Deviations from the C are marked DEVIATION and listed in docs/design/firmware.md, the TMote side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rain_twin.core import units
from rain_twin.core.protocol import (
    APF_REPLY_LEN,
    GRP_MAX_NEIGHBOURS,
    GRP_REPLY_LEN,
    I2C_START_BYTE,
    I2C_STOP_BYTE,
    MAX_ROBOTS,
    ApfReply,
    GrpStatus,
    I2CAddress,
    State,
)
from rain_twin.sim.contiki import Process, Wait
from rain_twin.tmote.crtk import Component, Interface, Runtime
from rain_twin.tmote.escape import ESCAPES, IR_NOTHING, RIGHT, EdgeFollow, ir_points, measured, sensor_points
from rain_twin.tmote.motor_stub import WHEEL_TABLES

# ``DECLARE_INTERFACE(icoac, {...})`` (A.1.1, §4.1.3)
ICOAC = Interface("icoac", (
    "COAC_initParam",
    "COAC_start",
    "COAC_setGoalInt",
    "COAC_robPositionInt",
    "COAC_robotIdentification",
    "COAC_robotRecognized",
))

# --- the busy waits ``for(nop = 0; nop < 10000; nop++);`` -------------------------------
# Wait = NOP_ITERATIONS x CYCLES_PER_NOP_ITERATION / MSP430_MCLK_HZ; derivation and sources
# in docs/design/firmware.md, "Timing budget of one COAC cycle".
#
# MCLK. The thesis's code matches Contiki 2.0 (2007-03) and 2.1 (2007-11): CRTK in the
# tree, the bit-banged platform/sky/dev/i2c.c. In both, cpu/msp430/msp430.c
# ``msp430_init_dco`` steps DCOCTL/BCSCTL1 until one period of ACLK = 32768/8 Hz spans
# ``DELTA`` = 600 SMCLK cycles, and BCSCTL2 = 0 makes MCLK = SMCLK = DCO: 600 x 4096 =
# 2 457 600 Hz, the ``F_CPU 2457600uL`` of platform/sky/contiki-conf.h. (3.9 MHz is the
# default only from Contiki commit 064f4488d, 2009-04-29; 8 MHz is the MSP430F1611's rated
# maximum, the figure of the thesis's §4.1.1.)
#
# Cycles. mspgcc of 2007 is GCC 3.2.3 (mspgcc manual), with Contiki's ``-Os``
# (cpu/msp430/Makefile.msp430). GCC before 4.1 keeps empty loops. Its loop pass
# (loop.c ``load_mems``) moves a non-volatile MEM with a constant address into a register
# for the loop when the loop has no call and no aliasing store, and stores it back after
# the loop; ``nop`` is such a MEM (a file-scope static, not volatile). So the counter
# runs in a register pair r14:r15 (cycles: mspgcc manual, "Instruction timing";
# MSP430x1xx user's guide, format-I table; #0/#1 are constant-generator operands):
#   add #1,r14 (1)  adc r15 (1)  tst r15 (1)  jne out (2)  cmp #10000,r14 (2)  jlo top (2)
# = 9 cycles. Kept in RAM it would be 4+4+4+2+5+2 = 21 (``CYCLES_PER_NOP_ITERATION_RAM``).
NOP_ITERATIONS = 10_000
MSP430_MCLK_HZ = 2_457_600
CYCLES_PER_NOP_ITERATION = 9
CYCLES_PER_NOP_ITERATION_RAM = 21     # the same loop with &nop operands (not used by default)
BUSY_WAIT_S = NOP_ITERATIONS * CYCLES_PER_NOP_ITERATION / MSP430_MCLK_HZ   # 0.03662 s

# --- the neighbour test (the C's RS) ---------------------------------------------------------
# CHOICE: ``threshSquare = (int)(RS*RS)`` compares the squared pixel distance of two disc
# centres with RS^2. The listing never defines RS (cac.h is not printed); in PSoC_GRP
# (A.2.1) the same name is the safety radius R_s in cm, in ``2*(RS+RC)*SCALING``. Read
# literally, RS = R_s = 10 would count a neighbour only within 10 px = 3 cm, so the GRP
# would never get one. The twin reads the COAC's RS as the GRP's touching distance
# 2(R_C + R_s) = 50 cm in floor pixels (164.9 px; RS^2 = 27 192 fits the C's 16-bit int),
# so the COAC reports exactly the discs PSoC_GRP counts (Fig. 2.9: the GRP drives when
# discs touch). docs/design/firmware.md (the TMote side) lists this choice.
COAC_RS_PX = 2 * units.RESERVED_RADIUS_CM * units.PX_PER_CM

# --- the IR vetoes (IR bytes, 0..255 = 0..50 cm, psoc_apf.Ir_Bytescale) ----------------------
# HALT when, with the GRP in control (HOLD: S3/S4/S5; ROLL, ROLL2: S1/S2/S3), a sensor reads
# closer than its threshold. The thesis gives no values; chosen for the Sharp GP2D12 the
# sensors are (docs/design/firmware.md, "The HALT thresholds", has the derivation):
# * the sensor peaks at 2.47 V, where the firmware's fit computes 8.6 cm (byte 43): no byte
#   below ~40 ever occurs, so the 5 cm (byte 25) of the clamped twin sensor could not fire;
# * at chassis contact (0..1.4 cm along each beam) the output has folded back to 0.4-0.9 V,
#   byte 131..255 with noise: contact never vetoes; the veto must come from the approach;
# * a byte the COAC uses is up to 0.68 s old, and one sensor's byte changes every 335 ms;
# * along the front beam the range closes at up to 0.148 m/s (ROLL), along the corner beams
#   at up to 0.12 m/s; the side beams look across the motion, but HOLD/ROLL2 pivot on the
#   wheel beside them and sweep the chassis through 13.4 cm of their beam.
THRESHOLD_FRONT_CM = 20.0       # S3: 0.148 m/s x (0.68 + 0.335) s + 1.4 + stop -> 22.4 cm true
THRESHOLD_CORNER_CM = 17.0      # S2, S4: 0.12 m/s x 1.015 s + 1.4 + stop -> 18.3 cm true
THRESHOLD_SIDE_CM = 13.0        # S1, S5: the pivot's 13.4 cm reach -> 13.8 cm true
THRESHOLD_S1 = int(THRESHOLD_SIDE_CM * 255 / 50)      # byte 66
THRESHOLD_S2 = int(THRESHOLD_CORNER_CM * 255 / 50)    # byte 86
THRESHOLD_S3 = int(THRESHOLD_FRONT_CM * 255 / 50)     # byte 102
THRESHOLD_S4 = THRESHOLD_S2
THRESHOLD_S5 = THRESHOLD_S1
THRESHOLDS = (THRESHOLD_S1, THRESHOLD_S2, THRESHOLD_S3, THRESHOLD_S4, THRESHOLD_S5)

# --- the APF veto (twin, opt-in ``[policy] apf_veto``; DEVIATION, docs/design/firmware.md) -------------
# In the C the HALT veto applies only to the GRP's states: with no neighbour (or the GRP
# saying STRAIGHT) the APF's state goes to the motors unchecked, and a flush-mounted GP2D12
# folds back below ~9.5 cm, so the APF hits what it approaches head-on and then pivots a
# front corner into it. With ``apf_veto`` the COAC checks the APF's state against the
# sensors on the side its motion sweeps (chassis 14 x 13 cm, axle through the centre,
# wheels at +-5.75 cm; models/rain2.xml):
# * STRAIGHT moves the front face: S2/S3/S4 at APF_STRAIGHT_THRESHOLDS. Vetoed, it becomes
#   the pivot away from the nearer front corner (HOLD if S4 reads at least S2, else
#   ROLL2) when that pivot's own sweep is clear, otherwise HALT;
# * HOLD pivots on the left wheel (counter-clockwise) and moves the chassis centre forward
#   at half the rim speed: the front-right corner, 14.1 cm from the pivot, moves forward
#   and reaches 7.1 cm beyond the front face, the front-left corner 6.3 cm beyond the left
#   face; only the right face (1.9 cm) stays clear: S2, S3, S4, S5;
# * ROLL2 pivots on the right wheel, the mirror image: S1, S2, S3, S4; ROLL (a right arc) the same.
# In a pivot the front sweep is the 7.1 cm reach at 0.11 m/s, not a run at 0.3 m/s: S3 and
# the far corner's beam (S2 in HOLD, S4 in ROLL2), which that corner moves along, use the
# side class threshold (13 cm, byte 66); the near corner and the side the COAC's.
APF_PIVOT_FRONT_THRESHOLD = THRESHOLD_S1     # byte 66: 13 cm through the fit
# STRAIGHT runs at V_STRAIGHT = 0.3 m/s, twice the GRP's fastest closing speed the COAC
# thresholds were sized for; over the byte's age and refresh (0.68 + 0.335 s) it covers
# 30 cm. The front beam's veto starts there. The corner beams (closing at 0.3 cos 45 deg
# = 0.21 m/s: 21 cm + 1.4 cm for a corner contact) are bounded from above by corridors:
# in tests/layouts/corridor.toml (50 cm wide) they read the walls at 24-27 cm, and a
# 26 cm threshold halts the robot there (measured, docs/design/firmware.md). A face across the path
# meets a corner beam at sqrt(2) x its forward distance, so with S3 dead (faults) the
# corner veto starts only 16 cm ahead of the front face.
APF_STRAIGHT_FRONT_CM = 30.0
APF_STRAIGHT_CORNER_CM = 23.0
APF_STRAIGHT_THRESHOLDS = {1: int(APF_STRAIGHT_CORNER_CM * 255 / 50),    # byte 117
                           2: int(APF_STRAIGHT_FRONT_CM * 255 / 50),     # byte 153
                           3: int(APF_STRAIGHT_CORNER_CM * 255 / 50)}   # byte 117
# the sensors a pivot's forward reach sweeps (S3, and the corner on the far side from the
# pivot wheel), checked at APF_PIVOT_FRONT_THRESHOLD; the others at the COAC thresholds
APF_PIVOT_FORWARD = {State.HOLD: (1, 2), State.ROLL: (2, 3), State.ROLL2: (2, 3)}
APF_SWEEP = {
    State.STRAIGHT: (1, 2, 3),
    State.HOLD: (1, 2, 3, 4),
    State.ROLL: (0, 1, 2, 3),
    State.ROLL2: (0, 1, 2, 3),
}

# The stall test (part of ``apf_veto``). The five beams leave ~40 deg sectors between them
# blind, and a GP2D12 touching an obstacle reads it far (fold-back): an obstacle that comes
# in through a blind sector is pushed on with every byte at "far". The COAC's one other
# view of the world is its own pose from the visual server: when the last
# APF_STALL_POSES own poses (10 Hz: 0.7 s) all came while the motors were driven and
# moved the robot less than APF_STALL_MOVE_CM and APF_STALL_TURN_DEG, the robot is
# pressing on something; the COAC then halts for good while the APF drives. Driven, it
# moves 21 cm (STRAIGHT) or turns 78 deg (a pivot) in 0.7 s; from rest, >= 10 cm.
APF_STALL_POSES = 7
APF_STALL_MOVE_CM = 2.0
APF_STALL_TURN_DEG = 8.0
MOTION_STATES = (State.STRAIGHT, State.HOLD, State.ROLL, State.ROLL2)

STATUS_ROBOT_LEN = 6   # SX SY THETA, 2 bytes each

# The watchdog's hold (DEVIATION, opt-in ``blind_hold_s``; tmote/main_process.py): a robot that stops
# getting its own fixes holds only where driving on blind could carry its reserved disc onto another
# robot's. The disc's path is checked every BLIND_PATH_STEP_S of driving (1.5 cm at cruise speed,
# well inside the 25 cm disc), against 2(R_C+R_s), the thesis's touching distance (§2.1, the COAC's
# COAC_RS_PX): the overlap itself, not the twin's widened touching margin, which is for robots that
# can see.
BLIND_PATH_STEP_S = 0.05
BLIND_OVERLAP_PX = COAC_RS_PX
# The longest blind drive the path test integrates. Without fix_timeout_s the horizon grows with the
# time since the last own fix, without bound; 60 s of straight drive at cruise speed is 18 m, three
# times across the 6 m open floor, so a disc the drive could meet is met before it (and the test stays
# a few thousand steps, not one per 50 ms of an hour-long blindness).
BLIND_PATH_MAX_S = 60.0


def disc_path_meets(pose_px: tuple[float, float, float], motion: tuple[float, float], horizon_s: float,
                    others_px: list[tuple[int, int]], distance_px: float = BLIND_OVERLAP_PX) -> bool:
    """Whether the reserved-disc centre of a robot at ``pose_px`` (x px, y px, theta deg: the firmware
    frame), driven at ``motion`` (cm/s, rad/s, +: a right turn, as escape.motion_on gives a wheel
    table's) for ``horizon_s`` or one whole turn, comes closer than ``distance_px`` to any of
    ``others_px`` (disc centres, px). The drive is cut at BLIND_PATH_MAX_S (an infinite horizon too)."""
    if not others_px:
        return False
    horizon_s = min(horizon_s, BLIND_PATH_MAX_S)
    x, y, th = float(pose_px[0]), float(pose_px[1]), math.radians(pose_px[2])
    v, om = motion[0] * units.PX_PER_CM, motion[1]
    rc = units.R_C_CM * units.PX_PER_CM
    if abs(om) > 1e-9:
        horizon_s = min(horizon_s, 2 * math.pi / abs(om))
    d2 = distance_px * distance_px
    steps = max(1, math.ceil(horizon_s / BLIND_PATH_STEP_S))
    dt = horizon_s / steps
    for _ in range(steps + 1):
        cx, cy = units.reserved_disc_centre(x, y, th, rc)
        if any((cx - ox) ** 2 + (cy - oy) ** 2 < d2 for ox, oy in others_px):
            return True
        x += v * math.cos(th) * dt
        y += v * math.sin(th) * dt
        th += om * dt
    return False


def _u16(buf: bytes | bytearray, i: int) -> int:
    return (buf[i] << 8) | buf[i + 1]


def _be(*values: int) -> bytes:
    return b"".join(bytes(((v >> 8) & 0xFF, v & 0xFF)) for v in values)


def add_to_buff(buff: bytearray, words: list[int], size: int, start_pos: int) -> None:
    """``add_to_buff``: store ``size`` bytes of 16-bit words high byte first at ``start_pos``.

    The C swaps each byte pair of the little-endian MSP430 words (``buff[i] = bytes[i+1]``
    for even i, ``buff[i] = bytes[i-1]`` for odd); on words that is big-endian order.
    """
    raw = b"".join(bytes((w & 0xFF, (w >> 8) & 0xFF)) for w in words)   # MSP430 memory
    i = 0
    while i < size:
        buff[start_pos + i] = raw[i + 1]
        i += 2
    i = 1
    while i < size:
        buff[start_pos + i] = raw[i - 1]
        i += 2


def _sweep_blocked(state: int, ir: tuple[int, ...], thresholds: tuple[int, ...]) -> bool:
    """Whether a sensor on the side ``state``'s motion sweeps reads below its threshold (APF veto)."""
    for k in APF_SWEEP[state]:
        limit = thresholds[k]
        if state == State.STRAIGHT:
            limit = max(limit, APF_STRAIGHT_THRESHOLDS[k])
        elif k in APF_PIVOT_FORWARD[state]:
            limit = min(limit, APF_PIVOT_FRONT_THRESHOLD)
        if ir[k] < limit:
            return True
    return False


def apf_vetoed(apf_state: int, ir: tuple[int, ...], thresholds: tuple[int, ...] = THRESHOLDS) -> int:
    """DEVIATION (opt-in ``apf_veto``): the APF's state, checked against the sensors its motion sweeps.

    STRAIGHT blocked (S2/S3/S4 below threshold) becomes the pivot away from the nearer
    front corner -- HOLD (left) if S4 reads at least S2, else ROLL2 (right) -- if that
    pivot's sweep is clear, else HALT. HOLD blocked (S2, S3 below the pivot's threshold,
    S4, S5) and ROLL/ROLL2 blocked (S1, S2, S3 and S4 below the pivot's threshold) are
    HALT. Anything else passes unchanged.
    """
    if apf_state not in APF_SWEEP or not _sweep_blocked(apf_state, ir, thresholds):
        return apf_state
    if apf_state == State.STRAIGHT:
        turn = State.HOLD if ir[3] >= ir[1] else State.ROLL2
        if not _sweep_blocked(turn, ir, thresholds):
            return int(turn)
    return int(State.HALT)


def decide(count_neigh: int, grp_state: int, apf: ApfReply,
           thresholds: tuple[int, ...] = THRESHOLDS, apf_veto: bool = False) -> int:
    """The end of ``CAC_start``: which state goes to the motors.

    No neighbours, or the GRP says STRAIGHT: the APF's state (with ``apf_veto``, a twin
    DEVIATION, checked by :func:`apf_vetoed`). Otherwise the GRP's state,
    but HALT if, in HOLD, S3/S4/S5 read below their thresholds (HOLD turns toward the
    disc side, S4/S5), or, in ROLL/ROLL2, S1/S2/S3 do (they turn the other way); any
    other GRP answer (GOAL_REACHED, garbage, 0xFF from a silent bus) is HALT. With
    ``apf_veto`` the GRP's pivots also HALT on the far corner their reach sweeps forward
    (S2 in HOLD, S4 in ROLL/ROLL2, below APF_PIVOT_FRONT_THRESHOLD).
    """
    ir = apf.ir
    if count_neigh == 0 or grp_state == State.STRAIGHT:
        return apf_vetoed(apf.state, ir, thresholds) if apf_veto else apf.state
    if grp_state == State.HOLD:
        if ir[2] < thresholds[2] or ir[3] < thresholds[3] or ir[4] < thresholds[4]:
            return State.HALT
        if apf_veto and ir[1] < APF_PIVOT_FRONT_THRESHOLD:     # the far corner's reach (S2)
            return State.HALT
        return State.HOLD
    if grp_state in (State.ROLL, State.ROLL2):
        if ir[0] < thresholds[0] or ir[1] < thresholds[1] or ir[2] < thresholds[2]:
            return State.HALT
        if apf_veto and ir[3] < APF_PIVOT_FRONT_THRESHOLD:     # the far corner's reach (S4)
            return State.HALT
        return int(grp_state)
    return State.HALT


@dataclass
class CoacMemory:
    """The component's statics (``static ... robot_information`` etc. of coac.c).

    ``robot_information`` holds the disc centres in raw pixels, ``[x1, y1, x2, y2, ...]``
    by robot id; ``status_robot`` the own pose in cm (SX, SY) and degrees (THETA), 2 bytes
    each, high first; ``status_robot_px`` the same in pixels; ``goal_robot`` GX, GY (cm),
    GTHETA.
    """

    robot_information: list[int] | None = None
    robot_ID: int = 0
    num_robots: int = 0
    recognized: int = 0
    neighbours: int = 0
    status_robot: bytearray = field(default_factory=lambda: bytearray(STATUS_ROBOT_LEN))
    status_robot_px: bytearray = field(default_factory=lambda: bytearray(STATUS_ROBOT_LEN))
    goal_robot: bytearray = field(default_factory=lambda: bytearray(STATUS_ROBOT_LEN))
    goalThreshold: int = 0
    goal_set: bool = False          # twin only: a FINAL_STATUS has been stored

    def centre(self, robot_id: int) -> tuple[int, int]:
        """Disc centre of ``robot_id`` in pixels, as stored."""
        assert self.robot_information is not None
        k = 2 * (robot_id - 1)
        return self.robot_information[k], self.robot_information[k + 1]

    def own_pose_px(self) -> tuple[int, int, int]:
        """The own pose as stored: SX, SY (pixels) and THETA (degrees) of ``status_robot_px``."""
        px = self.status_robot_px
        return _u16(px, 0), _u16(px, 2), _u16(px, 4)

    def other_centres(self) -> list[tuple[int, int]]:
        """The disc centres (pixels, as stored) of the other robots recognised."""
        return [self.centre(i + 1) for i in range(self.num_robots)
                if self.recognized & (1 << i) and i != self.robot_ID - 1]


@dataclass(frozen=True)
class CoacCycle:
    """What one ``COAC_start`` did, for the logger (bytes as on the bus)."""

    command: int
    goal_reached: bool
    apf_request: bytes = b""
    grp_status: bytes = b""
    apf_reply: ApfReply | None = None
    grp_state: int | None = None
    neighbours: int = 0                 # bit mask after the recomputation
    sent_neighbours: tuple[int, ...] = ()   # robot ids in the STATUS frame
    virtual_agents: tuple[tuple[int, int], ...] = ()
    follow: str | None = None           # apf_escape "follow_edge": "right"/"left" (the edge's side), "off", "gave_up"


class CoacBase(Component, abstract=True):
    """What every COAC variant shares: the tables, initParam, robPosition, setGoal, getters.

    ``bus`` is the TMote's I2C master (``write``/``read`` processes); ``memory`` the
    component data, shared between the variants of one robot (a fresh one if omitted).
    """

    provides = (ICOAC,)

    def __init__(self, bus, memory: CoacMemory | None = None, *,
                 apf_addr: int = I2CAddress.APF, grp_addr: int = I2CAddress.GRP,
                 busy_wait_s: float = BUSY_WAIT_S, rs_px: float = COAC_RS_PX,
                 thresholds: tuple[int, ...] = THRESHOLDS, apf_veto: bool = False,
                 ir_robot_mask: bool = False, apf_escape: str = "none", wheel_table: str = "thesis") -> None:
        if apf_escape not in ESCAPES:
            raise ValueError(f"apf_escape {apf_escape!r}: expected one of {', '.join(ESCAPES)}")
        self.bus = bus
        self.ir_robot_mask = bool(ir_robot_mask)   # twin, opt-in: the vetoes ignore IR points on robots (DEVIATION)
        self.apf_veto = bool(apf_veto)   # twin, opt-in: decide's APF veto and the stall test (DEVIATION)
        self.apf_escape = apf_escape     # twin, opt-in: the edge follow instead of the veto's halt (DEVIATION)
        # the follow's wheel test reads the Motor stub's table (``wheel_table``, as the robot's stub has it)
        self.edge = EdgeFollow(wheels=WHEEL_TABLES[wheel_table]) if apf_escape == "follow_edge" else None
        self.grp_pressed: int | None = None      # apf_escape: the GRP move that pressed on something
        self.own_poses: list[tuple[int, int, int, bool]] = []   # (x px, y px, deg, driven) for the stall test
        self.driving = False             # the last command moved the motors
        self.stall_latched = False
        self.rs_px = float(rs_px)
        self.thresholds = tuple(int(t) for t in thresholds)
        self.mem = memory if memory is not None else CoacMemory()
        self.apf_addr = int(apf_addr)
        self.grp_addr = int(grp_addr)
        self.busy_wait_s = float(busy_wait_s)
        self.last: CoacCycle | None = None
        self.cycles = 0
        self.ignored_positions = 0      # robPosition before initParam / bad id (the C crashes or skips)

    # --- construct/destroy -------------------------------------------------------------------
    def construct(self, crtk: Runtime) -> None:
        """``construct()``: statics to zero -- unless a variant already filled the shared memory."""
        if self.mem.robot_ID == 0:
            self.mem.robot_information = None
            self.mem.recognized = 0
            self.mem.neighbours = 0
            self.mem.goalThreshold = 0

    def destroy(self) -> None:
        """``destroy()`` calls CAC_resetParam -- only the component's own view; the shared
        memory is the robot's and stays (DEVIATION: the C frees the table)."""

    # --- icoac ---------------------------------------------------------------------------------
    def COAC_initParam(self, IdBot: int, numRobot: int) -> None:
        """``CAC_initParam``: own id and table size, masks cleared, a zeroed centre table."""
        if 0 < numRobot < MAX_ROBOTS + 1 and 0 < IdBot <= numRobot:
            m = self.mem
            m.robot_ID = int(IdBot)
            m.num_robots = int(numRobot)
            m.recognized = 0
            m.neighbours = 0
            # DEVIATION: malloc'd memory is uninitialised in the C (and re-malloc'd on each
            # call without free); the twin zeroes it. Only recognised entries are ever read.
            m.robot_information = [0] * (2 * int(numRobot))

    def COAC_resetParam(self) -> None:
        """``CAC_resetParam`` (internal in the C)."""
        self.own_poses.clear()
        self.stall_latched = False
        self.grp_pressed = None
        if self.edge is not None:
            self.edge.reset()
        self.mem.robot_ID = 0
        self.mem.recognized = 0
        self.mem.neighbours = 0
        self.mem.robot_information = None

    def COAC_robPositionInt(self, idBot: int, status: bytes, len_: int) -> None:
        """``CAC_robPositionInt``: store robot ``idBot``'s disc centre; for this robot its pose.

        ``status`` is the whole 12-byte datagram (``ID MT SX SY OR CX CY``). The own pose is
        kept in pixels and converted to cm with ``units.px_to_cm_fw`` (DEVIATION: in a wide
        integer; the C's 16-bit product overflows beyond 337 px).
        """
        m = self.mem
        status = bytes(status)
        if not 0 < idBot < MAX_ROBOTS + 1 or m.robot_information is None or idBot > m.num_robots \
                or len(status) < 12:
            # The C writes through a NULL or too-short table here; the twin ignores it.
            self.ignored_positions += 1
            return
        k = 2 * (idBot - 1)
        m.robot_information[k] = _u16(status, 8)
        m.robot_information[k + 1] = _u16(status, 10)
        m.recognized |= 1 << (idBot - 1)
        if idBot == m.robot_ID:
            for i in range(len_ - 6):
                m.status_robot_px[i] = status[i + 2]
            tmp = [units.px_to_cm_fw(_u16(m.status_robot_px, i)) for i in (0, 2)]
            add_to_buff(m.status_robot, tmp, 4, 0)
            m.status_robot[4] = m.status_robot_px[4]
            m.status_robot[5] = m.status_robot_px[5]
            if self.apf_veto:
                self.own_poses.append((*m.own_pose_px(), self.driving))
                del self.own_poses[:-APF_STALL_POSES]

    def COAC_setGoalInt(self, status: bytes, threshold: int, len_: int) -> Process[bool]:
        """``CAC_setGoalInt``: store the goal (cm, deg) and forward FINAL_STATUS to PSoC_GRP.

        ``status`` is the datagram without its ID byte (``MT SX SY OR CX CY``, ``len_`` = 11).
        DEVIATION: as printed, the C's ``while (i < 4)`` never advances ``i`` (the
        ``i += 2`` fell across a page break); the twin converts SX and SY.
        Returns the GRP's address ACK.
        """
        status = bytes(status)[:len_]
        m = self.mem
        tmp = [units.px_to_cm_fw(_u16(status, 1)), units.px_to_cm_fw(_u16(status, 3)), _u16(status, 5)]
        add_to_buff(m.goal_robot, tmp, 6, 0)
        m.goalThreshold = int(threshold) & 0xFF
        m.goal_set = True
        mess = bytes((I2C_START_BYTE,)) + status + bytes((I2C_STOP_BYTE,))
        acked = yield from self.bus.write(self.grp_addr, mess)
        return acked

    def COAC_robotIdentification(self) -> int:
        return self.mem.robot_ID

    def COAC_robotRecognized(self) -> int:
        return self.mem.recognized

    def COAC_start(self) -> Process[int]:
        raise NotImplementedError

    def stalled(self) -> bool:
        """The stall test of ``apf_veto``: the last APF_STALL_POSES own poses, all taken while
        driven, within APF_STALL_MOVE_CM and APF_STALL_TURN_DEG of the first (DEVIATION)."""
        poses = self.own_poses
        if len(poses) < APF_STALL_POSES or not all(p[3] for p in poses):
            return False
        x0, y0, t0 = poses[0][:3]
        move_px = APF_STALL_MOVE_CM * units.PX_PER_CM
        for x, y, t, _ in poses[1:]:
            turn = abs((t - t0 + 180) % 360 - 180)
            if math.hypot(x - x0, y - y0) >= move_px or turn >= APF_STALL_TURN_DEG:
                return False
        return True

    def on_robot(self, pt_cm: tuple[float, float], margin_cm: float = 0.0) -> bool:
        """§2.2 hypothesis 1 (tell an obstacle from a robot) by the localisation: an IR point
        (firmware cm) that may lie on another recognised robot's chassis, within R_C + its
        circumscribed radius (+ ``margin_cm``) of that robot's disc centre."""
        scale = units.PX_PER_CM
        reach = ROBOT_BODY_PX + margin_cm * scale
        return any(math.hypot(pt_cm[0] * scale - cx, pt_cm[1] * scale - cy) < reach
                   for cx, cy in self.mem.other_centres())

    def maybe_robot(self, pt_cm: tuple[float, float]) -> bool:
        """With ``apf_escape``: an IR point that another robot may have made, given that both
        poses are old (:meth:`on_robot` widened by ESCAPE_ROBOT_MARGIN_CM). The edge follow neither
        remembers it nor starts on it: a remembered robot is a block that has moved away."""
        return self.on_robot(pt_cm, ESCAPE_ROBOT_MARGIN_CM)

    def robot_may_touch(self) -> bool:
        """With ``apf_escape``: another recognised robot's chassis may touch this one's, both poses
        aged (:meth:`on_robot` of the own centre, widened by the own chassis' reach and
        ESCAPE_ROBOT_MARGIN_CM). A GRP move that does not follow its commands then may be pressed by
        that robot, which the GRP keeps apart (§2.1); the move is not held off for it."""
        x, y, _ = self.own_pose_cm()
        return self.on_robot((x, y), CHASSIS_REACH_CM + ESCAPE_ROBOT_MARGIN_CM)

    def blind_drive_overlaps(self, command: int, horizon_s: float, motion: dict[State, tuple[float, float]]) -> bool:
        """The watchdog's hold test (DEVIATION, ``blind_hold_s``): whether ``command``, driven on blind
        from the last own pose for ``horizon_s`` at ``motion`` (the robot's wheel table,
        escape.motion_on), would carry its reserved disc onto another recognised robot's last one."""
        if command not in MOTION_STATES:
            return False
        x, y, theta = self.mem.own_pose_px()
        return disc_path_meets((float(x), float(y), float(theta)), motion[State(command)], horizon_s,
                               self.mem.other_centres())

    def veto_view(self, apf: ApfReply) -> ApfReply:
        """What the HALT vetoes read (DEVIATION, ``ir_robot_mask``): the APF's reply with every IR
        byte whose point lies on another robot (:meth:`on_robot`) read as nothing; the robots are
        the GRP's to keep apart (§2.1), obstacles still stop the robot. Without the key, ``apf``."""
        if not self.ir_robot_mask:
            return apf
        pts = ir_sensor_points(self.mem.status_robot, apf.ir)
        ir = tuple(IR_NOTHING if p is not None and self.on_robot(p) else b for b, p in zip(apf.ir, pts))
        return apf if ir == apf.ir else ApfReply(ir, apf.state)   # type: ignore[arg-type]

    def own_pose_cm(self) -> tuple[float, float, float]:
        """The own pose as the COAC keeps it: firmware cm and degrees (SX, SY, THETA of status_robot)."""
        st = self.mem.status_robot
        return float(_u16(st, 0)), float(_u16(st, 2)), float(_u16(st, 4))

    def goal_cm(self) -> tuple[float, float]:
        return float(_u16(self.mem.goal_robot, 0)), float(_u16(self.mem.goal_robot, 2))

    def observe(self, apf: ApfReply) -> None:
        """With ``apf_escape``: every cycle's own pose and IR bytes into the edge follow's memory."""
        if self.edge is not None:
            self.edge.observe(self.own_pose_cm(), measured(apf.ir), self.maybe_robot)

    def follow_state(self) -> str | None:
        """What the edge follow is doing, for the log (None without ``apf_escape``)."""
        e = self.edge
        if e is None:
            return None
        if e.gave_up:
            return "gave_up"
        if e.encounter is None:
            return "off"
        return "right" if e.encounter.side == RIGHT else "left"

    def escape(self, apf: ApfReply, command: int) -> int:
        """``apf_escape = "follow_edge"`` (DEVIATION, with ``apf_veto``): the APF's own move if it is clear
        of the obstacle memory and the bytes read now; where it is not, follow the block's edge
        until Bug2's leave test holds (tmote/escape.py). ``command`` is the APF's state after the
        byte veto (kept only where the IR sees robots alone); returns the state to drive."""
        e = self.edge
        if e is None or not self.apf_veto:
            return command
        if e.gave_up:
            return int(State.HALT)
        pose, goal, ir = self.own_pose_cm(), self.goal_cm(), measured(apf.ir)
        if e.encounter is None:
            if apf.state not in MOTION_STATES or self.stall_latched:
                return command
            if e.move_clear(pose, apf.state, ir):
                return int(apf.state)    # the APF's own move, checked on the memory instead of the bytes
            now = ir_points(pose, ir)
            if now and all(self.maybe_robot(p) for p in now):
                return command        # only robots in sight: wait for them as the veto does
            e.start(pose, goal, ir)
        cmd = e.step(pose, goal, ir)
        return command if cmd is None else cmd

    def veto_grp_press(self, command: int) -> int:
        """With ``apf_escape``: a GRP move under which the stall or the pressing test fires is HALT,
        and stays HALT for as long as the GRP keeps answering that move (DEVIATION). The GRP's moves
        have only A.1.1's HALT thresholds, which a block met in a blind sector never trips. A GRP move
        that sweeps a point of the obstacle memory is HALT for this cycle (the memory holds no robot:
        the GRP keeps robots apart, the memory guards the blocks beside and behind the beams)."""
        if command in MOTION_STATES:
            if self.edge.sweeps_memory(self.own_pose_cm(), command):
                return int(State.HALT)
            if (self.stalled() or self.edge.pressed()) and not self.robot_may_touch():
                self.grp_pressed = command
        if command == self.grp_pressed:
            return int(State.HALT)
        self.grp_pressed = None
        return command

    def veto_stall(self, command: int) -> int:
        """With ``apf_veto``, HALT for good once the robot, driven by the APF, is stalled."""
        pressing = self.edge is not None and self.edge.pressed()     # apf_escape's faster tests
        if self.apf_veto and command in MOTION_STATES and (self.stall_latched or self.stalled() or pressing):
            self.stall_latched = True
            command = int(State.HALT)
        self.driving = command in MOTION_STATES
        return command

    # --- the shared parts of CAC_start ---------------------------------------------------------
    def goal_reached(self) -> bool:
        """Within ``goalThreshold`` cm of the goal (DEVIATION: wide integers; the C's 16-bit
        ``int`` squares overflow beyond 181 cm and could fake GOAL_REACHED)."""
        m = self.mem
        dx = _u16(m.status_robot, 0) - _u16(m.goal_robot, 0)
        dy = _u16(m.status_robot, 2) - _u16(m.goal_robot, 2)
        return dx * dx + dy * dy < m.goalThreshold * m.goalThreshold

    def goal_cycle(self, neighbours: int = 0) -> int:
        """A cycle that found the robot on its goal: GOAL_REACHED recorded (with the neighbour
        mask the cycle knew), the robot no longer driving, the edge follow told; the command."""
        self.last = CoacCycle(State.GOAL_REACHED, True, neighbours=neighbours)
        self.driving = False
        if self.edge is not None:
            self.edge.encounter = None     # on the goal a follow is over (Bug2 ends there)
            self.edge.commanded(State.GOAL_REACHED)
        return State.GOAL_REACHED

    def apf_request(self) -> bytes:
        """The 10 bytes for PSoC_APF: ``status_robot`` (SX SY THETA) + ``goal_robot[0:4]`` (GX GY)."""
        return bytes(self.mem.status_robot[:6]) + bytes(self.mem.goal_robot[:4])

    def update_neighbours(self) -> int:
        """The neighbour loop: for each recognised robot but this one, set or clear its bit.

        Squared pixel distance of the disc centres against ``RS*RS`` (DEVIATION: wide
        integers; the C's 16-bit ``int`` overflows beyond 181 px).
        """
        m = self.mem
        own = m.centre(m.robot_ID)
        rs2 = int(self.rs_px * self.rs_px)
        for i in range(m.num_robots):
            flag = 1 << i
            if m.recognized & flag and i != m.robot_ID - 1:
                cx, cy = m.centre(i + 1)
                dx, dy = own[0] - cx, own[1] - cy
                if dx * dx + dy * dy < rs2:
                    m.neighbours |= flag
                else:
                    m.neighbours &= ~flag & 0xFF
        return m.neighbours

    def neighbour_ids(self) -> list[int]:
        return [i + 1 for i in range(MAX_ROBOTS) if self.mem.neighbours & (1 << i)]

    def closest_neighbours(self, limit: int = GRP_MAX_NEIGHBOURS) -> list[int]:
        """The ``limit`` neighbours whose disc centres are closest to ours (ties: lower id)."""
        m = self.mem
        own = m.centre(m.robot_ID)

        def d2(rid: int) -> tuple[int, int]:
            cx, cy = m.centre(rid)
            return ((own[0] - cx) ** 2 + (own[1] - cy) ** 2, rid)

        return sorted(self.neighbour_ids(), key=d2)[:limit]

    def grp_status(self, centres: list[tuple[int, int]]) -> bytes:
        """The STATUS frame (Fig. 4.11): own pose and disc centre in pixels, then ``centres``.

        The header is on the page missing from the listing; reconstructed from Fig. 4.11
        and what PSoC_GRP parses: ``0x7D STATUS SX SY OR`` from ``status_robot_px``,
        ``CX CY`` from ``robot_information[robot_ID-1]``, ``N`` at byte 12, the centres
        from byte 13 (``add_to_buff(..., 4*j + 13)``), ``0x7E`` at ``4N + 13``.
        """
        m = self.mem
        cx, cy = m.centre(m.robot_ID)
        return GrpStatus(*m.own_pose_px(), cx, cy, tuple(centres)).encode()


class CoacStub(CoacBase):
    """The COAC of A.1.1: APF + GRP, the C's ``cac`` component."""

    def COAC_start(self) -> Process[int]:
        """``CAC_start``: goal test; APF request; neighbours; GRP STATUS; wait; read; decide.

        DEVIATIONS: the STATUS frame carries at most the two closest neighbours (PSoC_GRP
        reads only C2 and C3, and its 32-byte buffer cannot hold the C's up to seven); the
        buffer is a fresh one (the listing writes ``messForComponent`` after freeing it,
        unless the missing page re-allocated it).
        """
        self.cycles += 1
        if self.goal_reached():
            return self.goal_cycle(self.mem.neighbours)
        apf_msg = self.apf_request()
        yield from self.bus.write(self.apf_addr, apf_msg)
        neighbours = self.update_neighbours()
        count_neigh = neighbours.bit_count()
        chosen = self.closest_neighbours()
        grp_msg = self.grp_status([self.mem.centre(r) for r in chosen])
        yield from self.bus.write(self.grp_addr, grp_msg)
        yield Wait(self.busy_wait_s)
        apf = ApfReply.decode((yield from self.bus.read(self.apf_addr, APF_REPLY_LEN)))
        yield Wait(self.busy_wait_s)
        grp_state = (yield from self.bus.read(self.grp_addr, GRP_REPLY_LEN))[0]
        command = decide(count_neigh, grp_state, self.veto_view(apf), self.thresholds, self.apf_veto)
        self.observe(apf)
        if count_neigh == 0 or grp_state == State.STRAIGHT:
            command = self.veto_stall(self.escape(apf, command))
        else:
            if self.edge is not None:
                self.edge.encounter = None     # the GRP drives: a follow under way is over
                if self.apf_veto:              # the escape, like the veto it escapes, needs apf_veto
                    command = self.veto_grp_press(command)
            self.driving = command in MOTION_STATES
        if self.edge is not None:
            self.edge.commanded(command)
        self.last = CoacCycle(int(command), False, apf_msg, grp_msg, apf, grp_state, neighbours,
                              tuple(chosen), follow=self.follow_state())
        return command


class CoacApfOnly(CoacBase):
    """A COAC that drives on the APF alone: no GRP STATUS, no neighbours (§2.2's plain APF).

    The goal still goes to PSoC_GRP (``COAC_setGoalInt`` is shared) so that rebinding back
    to the full COAC finds the GRP with the right goal.
    """

    def COAC_start(self) -> Process[int]:
        self.cycles += 1
        if self.goal_reached():
            return self.goal_cycle()
        apf_msg = self.apf_request()
        yield from self.bus.write(self.apf_addr, apf_msg)
        yield Wait(self.busy_wait_s)
        apf = ApfReply.decode((yield from self.bus.read(self.apf_addr, APF_REPLY_LEN)))
        command = apf_vetoed(apf.state, apf.ir, self.thresholds) if self.apf_veto else apf.state
        self.observe(apf)
        command = self.veto_stall(self.escape(apf, command))
        if self.edge is not None:
            self.edge.commanded(command)
        self.last = CoacCycle(int(command), False, apf_msg, b"", apf, None, self.mem.neighbours,
                              follow=self.follow_state())
        return command


# --- the §2.2 variant: GRP with obstacle guards -------------------------------------------------
# Where the TMote firmware believes its sensors are: escape.SENSOR_MOUNT_CM (x forward, y toward
# +90 deg, S1's side, cm) with PSoC_APF's facings; escape.sensor_points turns IR bytes into points.
# A contact (§2.2, Fig. 2.7): the virtual agent is our own reserved disc mirrored across
# the obstacle's edge at the IR point, i.e. its centre at twice the disc-centre -> point
# vector. It counts when that mirror touches our disc by the COAC's own neighbour test
# (centres closer than RS, the GRP's touching distance): the IR point within
# (R_C + R_s) + margin/2 of the disc centre, hypothesis 3 ("the sensors detect at the
# disc's border") with the same margin real neighbours get.


def ir_sensor_points(status_robot: bytes, ir: tuple[int, ...]) -> list[tuple[float, float] | None]:
    """Per sensor S1..S5, the obstacle point (firmware-frame cm) it reads, None for nothing in range."""
    return sensor_points((_u16(status_robot, 0), _u16(status_robot, 2), _u16(status_robot, 4)), ir)


def ir_contact_points(status_robot: bytes, ir: tuple[int, ...]) -> list[tuple[float, float]]:
    """Obstacle points (firmware-frame cm) seen by the sensors that read something in range."""
    return [p for p in ir_sensor_points(status_robot, ir) if p is not None]


# Obstacle memory (a twin choice of this twin-only variant): the IR points seen, kept in
# the floor frame for as long as there is room, so a block seen ahead stays a virtual
# agent when the disc reaches it from a side no ray looks at (five rays, each every 335 ms,
# cannot give §2.2's hypothesis 2, the contact point). 32 points of 2 x 2 bytes fit the
# TMote's 10 KB RAM easily; points closer than MEMORY_MERGE_CM are merged.
OBSTACLE_MEMORY_POINTS = 32
MEMORY_MERGE_CM = 2.0
CHASSIS_REACH_CM = 9.6          # centre -> chassis' far corner: hypot(7.0, 6.5) of the 14 x 13 cm chassis
ROBOT_BODY_PX = (units.R_C_CM + CHASSIS_REACH_CM) * units.PX_PER_CM   # disc centre -> chassis' far corner
# apf_escape's margin round another robot's chassis (CoacBase.maybe_robot): where an IR point lands
# is off by what each robot moves while its pose ages, v L = 0.3 m/s x 0.43 s = 13 cm for the other
# robot's disc and 13 cm for our own pose (the latency L as in schema.TWIN_TOUCH_MARGIN_CM,
# docs/design/timing.md): 2 v L = 26 cm.
ESCAPE_ROBOT_MARGIN_CM = 26.0


class CoacGrpObstacle(CoacBase):
    """The §2.2 alternative (Fig. 2.6-2.7): the GRP alone, obstacles as virtual agents.

    Each cycle it reads the IR bytes first (APF request, wait, read), turns every IR
    point whose mirror disc would touch ours into a virtual agent: our disc centre
    mirrored across the edge at that point (the edge's normal is taken along the disc
    centre -> point line: five rays give no tangent), then sends the GRP a STATUS with the
    closest of real neighbours and virtual agents (two at most) and drives on the GRP's
    state. With no contact and no neighbour the GRP drives too (its cone is then full).
    ``memory_points`` (default :data:`OBSTACLE_MEMORY_POINTS`, 0 = none) keeps the IR
    points seen in the floor frame and makes virtual agents from all of them.

    §2.2's hypotheses 1-2 (tell an obstacle from a robot, know the contact point) do not
    hold for five single rays sampled every 335 ms: without the memory the disc's
    front-left, where HOLD sweeps, is seen late and on the Fig. 2.8 layout robot 1 ends
    pinned in HOLD against a block (tests/unit/test_coac.py pins both outcomes). PSoC_GRP runs
    A.2.1's automaton without §2.2's new guards (the STATUS frame cannot say which toucher
    is virtual), and at 10 Hz without the reference's sampled safety rule; the robots
    weave round the blocks in hold/roll/roll2 instead of following their edges in
    straight (docs/design/firmware.md, the TMote side).
    """

    def __init__(self, bus, memory: CoacMemory | None = None, *,
                 memory_points: int = OBSTACLE_MEMORY_POINTS, **kwargs) -> None:
        super().__init__(bus, memory, **kwargs)
        self.memory_points = int(memory_points)
        self.obstacle_points: list[tuple[float, float]] = []

    def COAC_start(self) -> Process[int]:
        self.cycles += 1
        if self.goal_reached():
            self.last = CoacCycle(State.GOAL_REACHED, True)
            return State.GOAL_REACHED
        m = self.mem
        apf_msg = self.apf_request()
        yield from self.bus.write(self.apf_addr, apf_msg)
        yield Wait(self.busy_wait_s)
        apf = ApfReply.decode((yield from self.bus.read(self.apf_addr, APF_REPLY_LEN)))
        neighbours = self.update_neighbours()
        own = m.centre(m.robot_ID)
        scale = units.PX_PER_CM
        candidates: list[tuple[float, tuple[int, int]]] = []
        for rid in self.neighbour_ids():
            cx, cy = m.centre(rid)
            candidates.append((math.hypot(own[0] - cx, own[1] - cy), (cx, cy)))
        virtual = []
        is_robot = self.on_robot     # an IR point that may lie on another robot is not an obstacle
        seen = [pt for pt in ir_contact_points(m.status_robot, apf.ir) if not is_robot(pt)]
        if self.memory_points:
            for pt in seen:
                if all(math.hypot(pt[0] - q[0], pt[1] - q[1]) >= MEMORY_MERGE_CM
                       for q in self.obstacle_points):
                    self.obstacle_points.append(pt)
            self.obstacle_points = [q for q in self.obstacle_points if not is_robot(q)]
            del self.obstacle_points[:-self.memory_points]
            seen = self.obstacle_points
        for px_cm, py_cm in seen:
            vx, vy = px_cm * scale - own[0], py_cm * scale - own[1]
            dist = math.hypot(vx, vy)
            if dist == 0 or 2 * dist >= self.rs_px:
                continue
            # Fig. 2.7: our disc mirrored across the edge's tangent at the contact point
            centre = (max(0, round(own[0] + 2 * vx)), max(0, round(own[1] + 2 * vy)))
            virtual.append(centre)
            candidates.append((2 * dist, centre))
        candidates.sort(key=lambda c: c[0])
        chosen = [c for _, c in candidates[:GRP_MAX_NEIGHBOURS]]
        grp_msg = self.grp_status(chosen)
        yield from self.bus.write(self.grp_addr, grp_msg)
        yield Wait(self.busy_wait_s)
        grp_state = (yield from self.bus.read(self.grp_addr, GRP_REPLY_LEN))[0]
        if grp_state in (State.STRAIGHT, State.HOLD, State.ROLL, State.ROLL2, State.GOAL_REACHED):
            command = int(grp_state)
        else:
            command = int(State.HALT)
        self.last = CoacCycle(command, False, apf_msg, grp_msg, apf, grp_state, neighbours,
                              (), tuple(virtual))
        return command
