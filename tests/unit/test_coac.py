"""The COAC and Motor stubs of A.1.1/A.1.2 against hand-made bytes from the C layouts.

No physics: the stubs run on a :class:`ProcessClock` and talk to recording I2C slaves
(or to the real PSoC programs) through a real :class:`I2CBus`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rain_twin.core import units

from rain_twin.tmote.crtk import Receptacle, Runtime
from rain_twin.tmote import coac as C
from rain_twin.tmote.coac import (
    BUSY_WAIT_S,
    ICOAC,
    CoacApfOnly,
    CoacGrpObstacle,
    CoacMemory,
    CoacStub,
    add_to_buff,
    decide,
)
from rain_twin.sim.contiki import ProcessClock
from rain_twin.tmote.motor_stub import (
    IMOTOR,
    V_HOLD,
    V_STRAIGHT,
    MotorStub,
    wheel_bytes,
)
from rain_twin.psoc.psoc_grp import PsocGrp
from rain_twin.hardware.i2c import I2CBus, transfer_time
from rain_twin.core.protocol import ApfReply, GrpStatus, I2CAddress, State

from fakes import Recorder

# robot 1 at pixel (400, 300), heading 90 deg, disc centre (450, 300)
STATUS_1 = bytes.fromhex("01 01 0190 012c 005a 01c2 012c")
# its goal: pixel (100, 200), 0 deg, goal disc centre (100, 150)
GOAL_1 = bytes.fromhex("01 02 0064 00c8 0000 0064 0096")


class Rig:
    def __init__(self, apf_answer=b"\xff\xff\xff\xff\xff\x01", grp_answer=b"\x01", cls=CoacStub, **kw):
        self.clock = ProcessClock()
        self.bus = I2CBus(self.clock)
        self.apf = Recorder(apf_answer)
        self.grp = Recorder(grp_answer)
        self.motor = Recorder(b"\x05\x06\x07")
        self.bus.attach(I2CAddress.APF, self.apf)
        self.bus.attach(I2CAddress.GRP, self.grp)
        self.bus.attach(I2CAddress.MOTOR, self.motor)
        self.records = []
        self.bus.subscribe(self.records.append)
        self.coac = cls(self.bus, **kw)
        self.coac.construct(None)
        self.coac.COAC_initParam(1, 8)

    def run(self, gen):
        return self.clock.run(gen)


def test_add_to_buff_writes_words_high_byte_first():
    buf = bytearray(8)
    add_to_buff(buf, [0x0190, 0x012C], 4, 2)
    assert bytes(buf) == bytes.fromhex("0000 0190 012c 0000")


def test_rob_position_keeps_pixels_and_cm_and_the_centre_table():
    rig = Rig()
    rig.coac.COAC_robPositionInt(1, STATUS_1, 12)
    m = rig.coac.mem
    assert bytes(m.status_robot_px) == bytes.fromhex("0190 012c 005a")
    # 400 px * 194 / 640 = 121 cm (the C's 16-bit product would wrap to 18), 300 px = 90 cm
    assert bytes(m.status_robot) == bytes.fromhex("0079 005a 005a")
    assert m.centre(1) == (450, 300)
    assert rig.coac.COAC_robotRecognized() == 0b1
    # another robot: only its centre and its bit
    rig.coac.COAC_robPositionInt(3, bytes.fromhex("03 01 0010 0020 0000 0011 0022"), 12)
    assert m.centre(3) == (0x11, 0x22) and rig.coac.COAC_robotRecognized() == 0b101
    assert bytes(m.status_robot) == bytes.fromhex("0079 005a 005a")


def test_set_goal_converts_both_coordinates_and_forwards_final_status_to_grp():
    rig = Rig()
    assert rig.run(rig.coac.COAC_setGoalInt(GOAL_1[1:], 10, 11)) is True
    # 100 px -> 30 cm, 200 px -> 60 cm (the listing's loop would convert only SX, forever)
    assert bytes(rig.coac.mem.goal_robot) == bytes.fromhex("001e 003c 0000")
    assert rig.coac.mem.goalThreshold == 10
    assert rig.grp.writes == [bytes.fromhex("7d 02 0064 00c8 0000 0064 0096 7e")]
    assert rig.apf.writes == []


def test_start_puts_the_c_messages_on_the_bus_in_order_with_the_busy_waits():
    rig = Rig(apf_answer=bytes.fromhex("ff ff ff ff ff 01"), grp_answer=b"\x02")
    rig.run(rig.coac.COAC_setGoalInt(GOAL_1[1:], 10, 11))
    rig.coac.COAC_robPositionInt(1, STATUS_1, 12)
    rig.records.clear()
    t0 = rig.clock()
    command = rig.run(rig.coac.COAC_start())
    # APF: SX SY THETA (cm, deg) + GX GY (cm), no start/stop bytes (Fig. 4.10)
    assert rig.apf.writes == [bytes.fromhex("0079 005a 005a 001e 003c")]
    # GRP STATUS: 7D TYPE SX SY OR CX CY N 7E in pixels (Fig. 4.11), no neighbours
    assert rig.grp.writes[-1] == bytes.fromhex("7d 01 0190 012c 005a 01c2 012c 00 7e")
    assert [(r.addr, r.rw, len(r.data)) for r in rig.records] == [
        (I2CAddress.APF, "w", 10), (I2CAddress.GRP, "w", 14), (I2CAddress.APF, "r", 6), (I2CAddress.GRP, "r", 1)]
    # two busy waits: between the GRP write and the APF read, and between the reads
    assert rig.records[2].t_start - rig.records[1].t_end == pytest.approx(BUSY_WAIT_S)
    assert rig.records[3].t_start - rig.records[2].t_end == pytest.approx(BUSY_WAIT_S)
    bus_time = transfer_time(10) + transfer_time(14) + transfer_time(6) + transfer_time(1)
    assert rig.clock() - t0 == pytest.approx(bus_time + 2 * BUSY_WAIT_S)
    assert rig.clock() - t0 == pytest.approx(0.07647, abs=1e-5)
    # no neighbours: the APF's state, whatever the GRP says
    assert command == State.STRAIGHT
    assert rig.coac.last.apf_reply == ApfReply((255,) * 5, 1) and rig.coac.last.grp_state == 2


def test_busy_wait_is_10000_iterations_of_9_msp430_cycles_at_contiki_2s_2_4576_mhz_dco():
    # msp430_init_dco (Contiki 2.0/2.1): 600 SMCLK cycles per ACLK/8 period of the 32 kHz crystal
    assert C.MSP430_MCLK_HZ == 600 * 32768 // 8 == 2_457_600
    # register-pair loop: add, adc, tst, jne, cmp #N, jlo = 1+1+1+2+2+2; in RAM: 4+4+4+2+5+2
    assert C.NOP_ITERATIONS == 10_000 and C.CYCLES_PER_NOP_ITERATION == 9
    assert C.CYCLES_PER_NOP_ITERATION_RAM == 21
    assert BUSY_WAIT_S == pytest.approx(0.036621, abs=1e-6)


def test_goal_reached_sends_nothing():
    rig = Rig()
    rig.run(rig.coac.COAC_setGoalInt(GOAL_1[1:], 10, 11))
    # 9 cm from the goal: (30+9, 60) cm -> pixel 39*640/194 = 128.7 -> 129 px gives 39 cm
    near = bytes.fromhex("01 01") + (129).to_bytes(2, "big") + (200).to_bytes(2, "big") + bytes(2) + bytes(4)
    rig.coac.COAC_robPositionInt(1, near, 12)
    rig.records.clear()
    assert rig.run(rig.coac.COAC_start()) == State.GOAL_REACHED
    assert rig.records == []


def test_goal_distance_does_not_overflow_16_bits():
    """150 cm away in x and y: the C's int squares overflow (45000 > 32767) and could fake GOAL_REACHED."""
    rig = Rig()
    rig.run(rig.coac.COAC_setGoalInt(bytes.fromhex("02 0000 0000 0000 0000 0000"), 10, 11))
    far = bytes.fromhex("01 01") + (495).to_bytes(2, "big") + (470).to_bytes(2, "big") + bytes(2) + bytes(4)
    rig.coac.COAC_robPositionInt(1, far, 12)
    assert not rig.coac.goal_reached()


def _status(rid: int, cx: int, cy: int, sx: int = 300, sy: int = 300) -> bytes:
    return bytes((rid, 1)) + b"".join(v.to_bytes(2, "big") for v in (sx, sy, 0, cx, cy))


def test_neighbours_at_the_touching_distance_and_the_two_closest_go_to_grp():
    assert C.COAC_RS_PX == pytest.approx(2 * 25 * 640 / 194)       # 164.9 px
    rig = Rig(grp_answer=b"\x02")
    rig.run(rig.coac.COAC_setGoalInt(GOAL_1[1:], 10, 11))
    rig.coac.COAC_robPositionInt(1, _status(1, 300, 300), 12)
    rig.coac.COAC_robPositionInt(2, _status(2, 300 + 160, 300), 12)    # touching (160 < 164.9)
    rig.coac.COAC_robPositionInt(3, _status(3, 300, 300 + 100), 12)    # touching, closer
    rig.coac.COAC_robPositionInt(4, _status(4, 300 - 120, 300), 12)    # touching, between
    rig.coac.COAC_robPositionInt(5, _status(5, 300, 300 - 166), 12)    # not touching
    command = rig.run(rig.coac.COAC_start())
    assert rig.coac.mem.neighbours == 0b01110
    frame = rig.grp.writes[-1]
    msg = GrpStatus.decode(frame)
    assert msg.neighbours == ((300, 400), (180, 300))                 # robots 3 and 4
    assert frame == bytes.fromhex("7d 01 012c 012c 0000 012c 012c 02 012c 0190 00b4 012c 7e")
    assert command == State.HOLD       # neighbours and GRP HOLD, nothing close on S3..S5
    # robot 3 moves away: its bit clears at the next cycle
    rig.coac.COAC_robPositionInt(3, _status(3, 300, 300 + 200), 12)
    rig.run(rig.coac.COAC_start())
    assert rig.coac.mem.neighbours == 0b01010


SIDE, CORNER, FRONT = C.THRESHOLD_S1, C.THRESHOLD_S2, C.THRESHOLD_S3   # 66, 86, 102 (docs/design/firmware.md)


@pytest.mark.parametrize("count, grp, ir, apf_state, expected", [
    (0, State.HOLD, (10, 10, 10, 10, 10), State.ROLL2, State.ROLL2),        # no neighbours: APF
    (1, State.STRAIGHT, (10, 10, 10, 10, 10), State.HOLD, State.HOLD),      # GRP straight: APF
    (1, State.HOLD, (10, 10, 255, 255, 255), State.STRAIGHT, State.HOLD),   # S1/S2 don't veto HOLD
    (1, State.HOLD, (255, 255, 255, CORNER - 1, 255), State.STRAIGHT, State.HALT),  # S4 does
    (1, State.HOLD, (255, 255, FRONT - 1, 255, 255), State.STRAIGHT, State.HALT),   # S3 does
    (1, State.HOLD, (255, 255, 255, 255, SIDE - 1), State.STRAIGHT, State.HALT),    # S5 does
    (1, State.HOLD, (255, 255, FRONT, CORNER, SIDE), State.STRAIGHT, State.HOLD),   # T is not below T
    (1, State.HOLD, (255, 255, 255, 255, CORNER - 1), State.STRAIGHT, State.HOLD),  # per sensor
    (1, State.ROLL, (SIDE - 1, 255, 255, 255, 255), State.STRAIGHT, State.HALT),    # S1 vetoes ROLL
    (1, State.ROLL, (255, 255, 255, 10, 10), State.STRAIGHT, State.ROLL),   # S4/S5 don't
    (2, State.ROLL2, (255, CORNER - 1, 255, 255, 255), State.STRAIGHT, State.HALT),
    (2, State.ROLL2, (255, 255, 255, 255, 255), State.STRAIGHT, State.ROLL2),
    (1, State.GOAL_REACHED, (255,) * 5, State.STRAIGHT, State.HALT),        # default: HALT
    (1, 0xFF, (255,) * 5, State.STRAIGHT, State.HALT),                      # silent GRP
])
def test_decision_rule(count, grp, ir, apf_state, expected):
    assert C.THRESHOLDS == (SIDE, CORNER, FRONT, CORNER, SIDE)
    assert decide(count, grp, ApfReply(ir, apf_state)) == expected


S_FRONT, S_CORNER = C.APF_STRAIGHT_THRESHOLDS[2], C.APF_STRAIGHT_THRESHOLDS[1]   # 153, 117: STRAIGHT's
P_FRONT = C.APF_PIVOT_FRONT_THRESHOLD                                          # 66: S3 in a pivot
CLEAR = (255,) * 5


@pytest.mark.parametrize("count, grp, ir, apf_state, expected", [
    # STRAIGHT: S2/S3/S4 at the APF's straight-run thresholds; blocked -> pivot away, if clear
    (0, State.HOLD, CLEAR, State.STRAIGHT, State.STRAIGHT),
    (0, State.HOLD, (10, 255, S_FRONT, 255, 10), State.STRAIGHT, State.STRAIGHT),   # S1/S5 don't; T not below T
    (0, State.HOLD, (255, 255, S_FRONT - 1, 255, 255), State.STRAIGHT, State.HOLD),  # head-on: S4 >= S2 -> left
    (0, State.HOLD, (255, S_CORNER - 1, 255, 255, 255), State.STRAIGHT, State.HOLD),  # right corner -> turn left
    (0, State.HOLD, (255, 255, 255, S_CORNER - 1, 255), State.STRAIGHT, State.ROLL2),  # left corner -> turn right
    (0, State.HOLD, (255, 200, 140, 150, 255), State.STRAIGHT, State.ROLL2),        # S4 nearer than S2 -> right
    (0, State.HOLD, (255, 255, 140, 255, SIDE - 1), State.STRAIGHT, State.HALT),    # HOLD's sweep (S5) blocked
    (0, State.HOLD, (255, 255, P_FRONT - 1, 255, 255), State.STRAIGHT, State.HALT),  # too close to pivot at all
    (0, State.HOLD, (255, 80, 100, 80, 255), State.STRAIGHT, State.HALT),            # both corners close: HALT
    # HOLD (left wheel stopped, pivots left, centre moves forward): S2, S3 (pivot threshold), S4, S5
    (0, State.HOLD, (10, P_FRONT, P_FRONT, CORNER, SIDE), State.HOLD, State.HOLD),   # S1 does not
    (0, State.HOLD, (255, P_FRONT - 1, 255, 255, 255), State.HOLD, State.HALT),     # the far corner's reach
    (0, State.HOLD, (255, 255, P_FRONT - 1, 255, 255), State.HOLD, State.HALT),
    (0, State.HOLD, (255, 255, 255, CORNER - 1, 255), State.HOLD, State.HALT),
    (0, State.HOLD, (255, 255, 255, 255, SIDE - 1), State.HOLD, State.HALT),
    # ROLL2 (right wheel stopped, pivots right) and ROLL: S1, S2, S3, S4
    (0, State.HOLD, (SIDE, CORNER, P_FRONT, P_FRONT, 10), State.ROLL2, State.ROLL2),  # S5 does not
    (0, State.HOLD, (SIDE - 1, 255, 255, 255, 255), State.ROLL2, State.HALT),
    (0, State.HOLD, (255, CORNER - 1, 255, 255, 255), State.ROLL2, State.HALT),
    (0, State.HOLD, (255, 255, 255, P_FRONT - 1, 255), State.ROLL2, State.HALT),
    (0, State.HOLD, (255, 255, P_FRONT - 1, 255, 255), State.ROLL, State.HALT),
    # the GRP saying STRAIGHT with neighbours: the APF drives, vetoed the same way
    (1, State.STRAIGHT, (255, 255, S_FRONT - 1, 255, 255), State.STRAIGHT, State.HOLD),
    # the GRP driving: the thesis's veto, plus the pivot's far corner (S2 in HOLD, S4 in ROLL/ROLL2)
    (1, State.HOLD, (255, 255, 255, 255, 255), State.STRAIGHT, State.HOLD),
    (1, State.ROLL, (255, 255, FRONT - 1, 255, 255), State.STRAIGHT, State.HALT),
    (1, State.HOLD, (255, P_FRONT - 1, 255, 255, 255), State.STRAIGHT, State.HALT),
    (1, State.HOLD, (10, P_FRONT, 255, 255, 255), State.STRAIGHT, State.HOLD),
    (1, State.ROLL2, (255, 255, 255, P_FRONT - 1, 255), State.STRAIGHT, State.HALT),
    (2, State.ROLL, (255, 255, 255, P_FRONT, 10), State.STRAIGHT, State.ROLL),
])
def test_apf_veto_decision_rule(count, grp, ir, apf_state, expected):
    """apf_veto (twin, opt-in): the APF's state against the sensors its motion sweeps (docs/design/firmware.md)."""
    assert (S_FRONT, S_CORNER, P_FRONT) == (153, 117, 66)
    assert decide(count, grp, ApfReply(ir, apf_state), apf_veto=True) == expected


def test_without_apf_veto_the_apf_state_passes_whatever_the_sensors_read():
    for state in (State.STRAIGHT, State.HOLD, State.ROLL2):
        assert decide(0, State.HOLD, ApfReply((0,) * 5, state)) == state


def test_apf_straight_threshold_fires_on_a_gp2d12_from_30_cm_and_the_pivot_one_is_reachable():
    """STRAIGHT's byte 153 (30 cm through the fit) fires from 30 cm true at -3 sigma of noise
    (a typical unit: 34 cm) and never beyond 40 cm at +3 sigma; the
    pivot's S3 byte 66 is one the sensor produces before its peak (byte 43)."""
    from rain_twin.hardware import ir

    three_sigma = 3 * ir.IR_NOISE_V
    assert all(_gp2d12_byte(d, -three_sigma) < S_FRONT for d in np.arange(ir.D_PEAK_CM, 30.0, 0.5))
    assert _gp2d12_byte(34.0) < S_FRONT <= _gp2d12_byte(40.0, +three_sigma)
    # the corner beams' byte 117 (23 cm through the fit): from 23 cm at -3 sigma, never beyond 30 cm
    assert all(_gp2d12_byte(d, -three_sigma) < S_CORNER for d in np.arange(ir.D_PEAK_CM, 23.0, 0.5))
    assert _gp2d12_byte(26.0) < S_CORNER <= _gp2d12_byte(30.0, +three_sigma)
    assert _gp2d12_byte(ir.D_PEAK_CM) < P_FRONT


def test_apf_only_variant_applies_the_apf_veto():
    rig = Rig(apf_answer=bytes((255, 255, 100, 255, 255, State.STRAIGHT)), cls=CoacApfOnly, apf_veto=True)
    rig.run(rig.coac.COAC_setGoalInt(GOAL_1[1:], 10, 11))
    rig.coac.COAC_robPositionInt(1, STATUS_1, 12)
    assert rig.run(rig.coac.COAC_start()) == State.HOLD


def _own_pose(x_px, y_px, deg):
    """Robot 1's localisation datagram: ID MT SX SY OR CX CY (disc centre beside it)."""
    return bytes((1, 1)) + b"".join(v.to_bytes(2, "big") for v in (x_px, y_px, deg % 360, x_px, y_px + 50))


@pytest.mark.parametrize("apf_veto, moves, expected", [
    (True, [(0, 0)] * 8, State.HALT),                  # driven, 7 poses within 2 cm / 8 deg: stalled
    (True, [(0, 0)] * 6, State.STRAIGHT),              # 6 poses are not 0.7 s
    (True, [(k * 2, 0) for k in range(8)], State.STRAIGHT),   # 12 px = 3.6 cm in 0.6 s: moving
    (True, [(0, k) for k in range(8)], State.HALT),    # 1 px per pose: 6 px = 1.8 cm: stalled
    (False, [(0, 0)] * 8, State.STRAIGHT),             # the thesis: no stall test
])
def test_stall_test_halts_an_apf_driven_robot_whose_pose_does_not_change(apf_veto, moves, expected):
    rig = Rig(apf_answer=bytes((255,) * 5 + (State.STRAIGHT,)), apf_veto=apf_veto)
    rig.run(rig.coac.COAC_setGoalInt(GOAL_1[1:], 10, 11))
    for dx, dy in moves:
        rig.coac.COAC_robPositionInt(1, _own_pose(200 + dx, 300 + dy, 0), 12)
        command = rig.run(rig.coac.COAC_start())
    assert command == expected
    if expected == State.HALT:          # latched: a pose change later does not release it
        rig.coac.COAC_robPositionInt(1, _own_pose(260, 300, 0), 12)
        assert rig.run(rig.coac.COAC_start()) == State.HALT


def test_stall_test_ignores_poses_taken_while_halted_and_turns():
    rig = Rig(apf_answer=bytes((255, 255, 255, 255, 255, State.HOLD)), apf_veto=True)
    rig.run(rig.coac.COAC_setGoalInt(GOAL_1[1:], 10, 11))
    for k in range(10):                 # a pivot: the heading turns 11 deg per pose
        rig.coac.COAC_robPositionInt(1, _own_pose(200, 300, 11 * k), 12)
        assert rig.run(rig.coac.COAC_start()) == State.HOLD
    rig.coac.driving = False            # halted: poses that do not change are no stall
    for _ in range(8):
        rig.coac.COAC_robPositionInt(1, _own_pose(200, 300, 99), 12)
        rig.coac.driving = False
    assert not rig.coac.stalled()


def _gp2d12_byte(true_cm, dv=0.0):
    """The byte PSoC_APF computes for a datasheet-typical GP2D12 (hardware/ir.py) at ``true_cm``."""
    from rain_twin.psoc.psoc_apf import adc_to_volts, ir_byte, ir_distance_cm
    from rain_twin.hardware import ir
    return ir_byte(ir_distance_cm(adc_to_volts(ir.adc_counts(ir.gp2d12_voltage(true_cm) + dv))))


@pytest.mark.parametrize("threshold, veto_from_cm, never_cm", [
    (FRONT, 20.0, 25.0),        # S3: starts 22.4 cm out (typical unit)
    (CORNER, 16.0, 21.0),       # S2/S4: 18.4 cm
    (SIDE, 12.0, 16.0),         # S1/S5: 13.8 cm, beyond the pivot's 13.4 cm sweep
])
def test_halt_thresholds_fire_on_bytes_a_gp2d12_produces_before_contact(threshold, veto_from_cm, never_cm):
    """The veto bytes against the sensor's real characteristic: reachable (the peak gives
    byte 43), fired from the derived range even at -3 sigma, never from farther at +3
    sigma, and not by a contact, which the fold-back reads as far (docs/design/firmware.md)."""
    from rain_twin.hardware import ir

    three_sigma = 3 * ir.IR_NOISE_V
    assert (SIDE, CORNER, FRONT) == (66, 86, 102)
    assert _gp2d12_byte(ir.D_PEAK_CM) == 43 < threshold
    assert _gp2d12_byte(veto_from_cm, -three_sigma) < threshold
    assert _gp2d12_byte(never_cm, +three_sigma) >= threshold
    for contact_cm in (0.0, 1.0, 1.41):          # S1/S3/S5 flush: 0 cm; S2/S4 corner: 1.4 cm
        assert _gp2d12_byte(contact_cm, +three_sigma) >= threshold
    assert all(_gp2d12_byte(d) < threshold for d in np.arange(4.9, veto_from_cm, 0.1))


def test_silent_psocs_are_nacked_and_the_robot_stops():
    """APF and GRP absent: writes NACKed, reads 0xFF; the 0xFF state makes the motor stub send 0/0."""
    rig = Rig()
    rig.bus.detach(I2CAddress.APF)
    rig.bus.set_nack(I2CAddress.GRP)
    rig.run(rig.coac.COAC_setGoalInt(GOAL_1[1:], 10, 11))
    rig.coac.COAC_robPositionInt(1, STATUS_1, 12)
    command = rig.run(rig.coac.COAC_start())
    assert command == 0xFF
    assert rig.bus.nacks == 5          # setGoal, APF write, GRP write, APF read, GRP read
    motor = MotorStub(rig.bus)
    assert rig.run(motor.commandToMotor(command)) == (0, 0)
    assert rig.motor.writes[-1] == bytes.fromhex("7d 12 00 00 7e")


@pytest.mark.parametrize("state, frame", [
    (State.STRAIGHT, "7d 12 50 50 7e"),     # V_STRAIGHT = 80 on both
    (State.HOLD, "7d 12 3c 00 7e"),         # DX = V_HOLD = 60, SX = 0
    (State.ROLL, "7d 12 1a 35 7e"),         # 80/3 = 26, 2*80/3 = 53
    (State.ROLL2, "7d 12 00 3c 7e"),        # DX = 0, SX = V_HOLD
    (State.GOAL_REACHED, "7d 12 00 00 7e"),
    (State.HALT, "7d 12 00 00 7e"),
    (0x42, "7d 12 00 00 7e"),
])
def test_motor_stub_frames(state, frame):
    rig = Rig()
    motor = MotorStub(rig.bus)
    u = rig.run(motor.commandToMotor(state))
    assert rig.motor.writes == [bytes.fromhex(frame)]
    assert u == wheel_bytes(state)
    assert (V_STRAIGHT, V_HOLD) == (80, 60)
    assert rig.clock() == pytest.approx(transfer_time(5))


def test_init_param_refuses_what_the_c_refuses_and_positions_before_it_are_ignored():
    rig = Rig()
    fresh = CoacStub(rig.bus)
    fresh.construct(None)
    fresh.COAC_robPositionInt(1, STATUS_1, 12)          # the C writes through NULL here
    assert fresh.ignored_positions == 1
    fresh.COAC_initParam(9, 8)
    fresh.COAC_initParam(3, 9)
    fresh.COAC_initParam(0, 8)
    assert fresh.COAC_robotIdentification() == 0
    fresh.COAC_initParam(3, 8)
    assert fresh.COAC_robotIdentification() == 3


def test_apf_only_variant_never_talks_to_grp_after_the_goal():
    rig = Rig(apf_answer=bytes.fromhex("ff ff ff ff ff 04"), cls=CoacApfOnly)
    rig.run(rig.coac.COAC_setGoalInt(GOAL_1[1:], 10, 11))
    rig.coac.COAC_robPositionInt(1, STATUS_1, 12)
    rig.coac.COAC_robPositionInt(2, _status(2, 460, 300), 12)   # a touching neighbour
    n_grp = len(rig.grp.writes)
    t0 = rig.clock()
    assert rig.run(rig.coac.COAC_start()) == State.ROLL2
    assert len(rig.grp.writes) == n_grp
    assert rig.clock() - t0 == pytest.approx(transfer_time(10) + BUSY_WAIT_S + transfer_time(6))


def test_grp_obstacle_variant_turns_an_ir_contact_into_a_virtual_agent():
    # robot at (300, 300) px heading 0, its disc centre 15 cm to the -Y side: (300, 250.5)
    # S3 (front) sees a wall at 10 cm (byte 51)
    rig = Rig(apf_answer=bytes((255, 255, 51, 255, 255, 2)), grp_answer=b"\x02", cls=CoacGrpObstacle)
    rig.run(rig.coac.COAC_setGoalInt(GOAL_1[1:], 10, 11))
    rig.coac.COAC_robPositionInt(1, _status(1, 300, 250, sx=300, sy=300), 12)
    assert rig.run(rig.coac.COAC_start()) == State.HOLD            # the GRP drives
    msg = GrpStatus.decode(rig.grp.writes[-1])
    assert len(msg.neighbours) == 1 == len(rig.coac.last.virtual_agents)
    vx, vy = msg.neighbours[0]
    # Fig. 2.7: our disc centre mirrored across the edge at the IR point, which is 17 cm
    # ahead of the robot (S3 mounted 7 cm forward, reading 10 cm): the point is the midpoint
    (px, py), = C.ir_contact_points(rig.coac.mem.status_robot, (255, 255, 51, 255, 255))
    assert ((vx + 300) / 2, (vy + 250) / 2) == pytest.approx((px * units.PX_PER_CM, py * units.PX_PER_CM), abs=1.0)
    d = ((vx - 300) ** 2 + (vy - 250) ** 2) ** 0.5
    assert d < C.COAC_RS_PX             # inside the touching distance: the GRP counts it
    assert vx > 300                     # beyond the wall, ahead of the robot
    # and PSoC_GRP counts it as a toucher
    grp = PsocGrp()
    grp.on_write(rig.grp.writes[0])     # the goal
    grp.on_write(rig.grp.writes[-1])
    assert grp.num_touchers == 1


def test_crtk_rebinding_keeps_the_shared_memory():
    rt = Runtime()
    rig = Rig()
    mem = CoacMemory()
    rt.register(CoacStub(rig.bus, mem), "cac")
    rt.register(CoacApfOnly(rig.bus, mem), "coac_apf_only")
    rt.register(MotorStub(rig.bus), "motor")
    rec, rec1 = Receptacle(ICOAC, label="rec"), Receptacle(IMOTOR, label="rec1")
    rt.connect("cac", rec)
    rt.connect("motor", rec1)
    rec.COAC_initParam(2, 8)
    rig.clock.run(rec.COAC_setGoalInt(GOAL_1[1:], 10, 11))
    rt.connect("coac_apf_only", rec)
    assert rt.events[-1].kind == "rebind" and rt.events[-1].previous == "cac"
    assert rec.COAC_robotIdentification() == 2 and bytes(mem.goal_robot) == bytes.fromhex("001e 003c 0000")


def _fig28_run(tmp_path, memory_points=None, seed=1, duration_s=60.0, timing=None):
    from dataclasses import replace

    from rain_twin.scenario import schema as scenario
    from rain_twin.apps.run import ScenarioRun

    sc = replace(scenario.load("two_agents_three_obstacles"), localization="truth", seed=seed,
                 duration_s=duration_s)
    if timing is not None:
        sc = replace(sc, timing=timing)
    run = ScenarioRun(sc, tmp_path, render=False, progress=False)
    if memory_points is not None:
        for robot in run.robots.values():
            robot.coacs["coac_grp_obstacle"].memory_points = memory_points
    return run


@pytest.mark.system
def test_grp_obstacle_on_fig28_both_arrive_without_contact(tmp_path):
    """The firmware twin on Fig. 2.8's layout (two_agents_three_obstacles, truth mode, seed
    3, one of the 8 of seeds 1-10 where both arrive: tests/system/test_figures.py holds the band, and
    docs/design/firmware.md, "Alternative COACs", the seeds): both robots arrive, nothing touches,
    the reserved discs stay apart, and robot 1 (agent 0) goes round the cluster: its disc
    centre sweeps more than half a turn round it, clockwise in the world, i.e.
    counter-clockwise in the mirrored firmware frame, as §2.2 says. Agent 1 sliding along
    one block does not happen (pinned below)."""
    from rain_twin.analysis import read_log, state_share

    run = _fig28_run(tmp_path, seed=3)
    result = run.run()
    s = result.summary
    assert all(r["goal_reached"] and r["collisions"] == 0 for r in s["robots"].values()), s["robots"]
    assert s["min_reserved_disc_distance_m"] >= 2 * units.RESERVED_RADIUS_CM / 100
    log = read_log(result.mcap)
    p = log.poses[1]
    cx, cy = p.x - 0.15 * np.sin(p.theta), p.y + 0.15 * np.cos(p.theta)
    a = np.unwrap(np.arctan2(cy + 0.02, cx))
    assert a[-1] - a[0] < -0.9 * math.pi
    # What it does not do (pinned): follow an edge in straight, as agent 1 slides along the
    # bar in the reference. At 10 Hz, without the reference's sampled safety rule, roll and
    # roll2 creep into the virtual toucher and hold swings out: the robots weave round the
    # blocks in hold/roll/roll2; STRAIGHT is < 1 % of the run (seeds 1-5; docs/design/firmware.md).
    for rid in (1, 2):
        assert state_share(log.states(rid), s["sim_time_s"]).get("STRAIGHT", 0.0) < 0.05


@pytest.mark.integration
def test_grp_obstacle_on_fig28_is_pinned_in_hold_without_obstacle_memory(tmp_path):
    """Why the obstacle memory is there: with virtual agents from the current IR bytes only
    (``memory_points=0``) the claim fails. Robot 1 drives at block_west with its front
    sensor reading the block, gets virtual agents only when the block is already inside
    its reserved disc (five narrow beams do not see the disc's front-left, where HOLD
    sweeps), and then sits in HOLD pressed against the block (outcome ``pinned``). The mechanism is
    shown on the exact timing it was measured on (``[timing] model = "lockstep"``): under the lab's
    timing the robot is pinned the same way, but the virtual agents need not come and go.
    """
    run = _fig28_run(tmp_path, memory_points=0, duration_s=20.0, timing="lockstep")
    cycles = []
    r1 = run.robots[1]
    r1.process.on_cycle.append(lambda cmd, u: cycles.append(
        (r1.tmote.time(), int(cmd), r1.coac.last, r1.grp.last_guards, r1.disc_centre())))
    s = run.run().summary["robots"]
    assert not s["1"]["goal_reached"] and not s["2"]["goal_reached"]
    assert s["1"]["collisions_by_geom"].get("block_west", 0) > 100       # pressed on it
    late = [c for c in cycles if c[0] > 10.0]
    hold = [c for c in late if c[1] == State.HOLD]
    assert len(hold) > 0.9 * len(late)
    assert s["1"]["outcome"] == "pinned"
    # Pressed on the block, the GP2D12 folds back (hardware/ir.py) and reads it far: virtual
    # agents come and go with the fold-back (about half the HOLD cycles, seed 1), which the
    # memory bridges. Whenever there is one, the heading is out of the cone.
    with_agents = [c for c in hold if c[2].virtual_agents]
    assert 0 < len(with_agents) < 0.9 * len(hold)
    assert all(not c[3].theta_in_cone for c in with_agents)
    # when the final HOLD began the reserved disc already reached into block_west (centre
    # closer than R_C + R_s to it): the contact was seen too late for §2.2's argument
    k = max(i for i, c in enumerate(cycles) if c[1] != State.HOLD) + 1
    cx, cy = cycles[k][4]
    dx = max(abs(cx + 0.20) - 0.08, 0.0)
    dy = max(abs(cy - 0.12) - 0.11, 0.0)
    assert math.hypot(dx, dy) < units.RESERVED_RADIUS_CM / 100


@pytest.mark.parametrize("mask, robot_there, expected", [
    (False, True, State.HALT),      # A.1.1 as printed: S3 reads the robot ahead, HALT
    (True, True, State.HOLD),       # ir_robot_mask: the point is on robot 2, the GRP's HOLD stands
    (True, False, State.HALT),      # ... an obstacle still halts it
])
def test_ir_robot_mask_lets_the_grp_keep_robots_apart_and_still_halts_at_obstacles(mask, robot_there, expected):
    """DEVIATION ``ir_robot_mask`` (twin profile): §2.2's hypothesis 1 by the localisation. Two
    robots whose HOLD brings them within IR range of each other would both HALT for good under
    A.1.1's veto; with the mask the vetoes read a byte whose point lies on a recognised robot's
    chassis as nothing."""
    ir = (255, 255, 51, 255, 255)            # S3 (front) reads 10 cm: below its HALT threshold
    rig = Rig(apf_answer=bytes((*ir, 1)), grp_answer=b"\x02", ir_robot_mask=mask)
    rig.run(rig.coac.COAC_setGoalInt(GOAL_1[1:], 10, 11))
    rig.coac.COAC_robPositionInt(1, _status(1, 300, 250, sx=300, sy=300), 12)
    (px, py), = C.ir_contact_points(rig.coac.mem.status_robot, ir)
    s = units.PX_PER_CM
    # robot 2's disc centre: on the IR point (robot there), or 40 cm to the side: a neighbour, and
    # what S3 sees is a block
    cx, cy = (round(px * s), round(py * s)) if robot_there else (300, 250 + round(40 * s))
    rig.coac.COAC_robPositionInt(2, _status(2, cx, cy, sx=cx, sy=cy), 12)
    rig.coac.mem.recognized |= 0b11
    assert rig.coac.on_robot((px, py)) is robot_there
    assert rig.run(rig.coac.COAC_start()) == expected
    assert rig.coac.last.apf_reply.ir == ir      # the log keeps the bytes the APF sent


# --- the watchdog's hold guard (blind_hold_s): where a blind drive carries the disc --------------
def _blind_coac(*others: tuple[int, int, int]) -> "C.CoacStub":
    """A COAC whose robot 1 is at pixel (300, 240) heading 0 (+X), with other robots' disc centres."""
    from rain_twin.core.protocol import Localization, MsgType

    coac = C.CoacStub(I2CBus(ProcessClock()))
    coac.construct(None)
    coac.COAC_initParam(1, 8)
    cx, cy = units.reserved_disc_centre(300, 240, 0.0, units.R_C_CM * units.PX_PER_CM)
    coac.COAC_robPositionInt(1, Localization(1, MsgType.STATUS, 300, 240, 0, round(cx), round(cy)).encode(), 12)
    for rid, ox, oy in others:
        coac.COAC_robPositionInt(rid, Localization(rid, MsgType.STATUS, ox, oy, 0, ox, oy).encode(), 12)
    return coac


def test_on_grp_radii_a_held_disc_stays_put_and_a_roll2_disc_circles_twice_r_c():
    """disc_path_meets integrates the disc centre along the wheel table's arcs: grp_radii's HOLD turns on
    the R_C circle about the disc (§2.1), so the disc stays where it is; its ROLL2 turns right on R_C, so
    the disc circles 2 R_C about the turning centre, R_C to the robot's right."""
    from rain_twin.tmote.escape import motion_on
    from rain_twin.tmote.motor_stub import GRP_RADII_TABLE
    mot = motion_on(GRP_RADII_TABLE)
    px = units.PX_PER_CM
    rc = units.R_C_CM * px
    pose = (300.0, 240.0, 0.0)          # heading +X: the disc at y - R_C, the right turn's centre at y + R_C
    disc = (300.0, 240.0 - rc)
    near = [(round(disc[0] + 12 * px), round(disc[1]))]        # 12 cm from the disc
    assert C.disc_path_meets(pose, mot[State.HOLD], 5.0, near, 13 * px)
    assert not C.disc_path_meets(pose, mot[State.HOLD], 5.0, near, 11 * px)   # HOLD: within 1 cm of where it was
    # ROLL2: the disc reaches 4 R_C (60 cm) beyond itself, on the robot's right: a disc centre 55 cm
    # below it (image +Y) is met within 10 cm; none of the same distance above it (the way it turns from)
    below, above = (300, round(disc[1] + 55 * px)), (300, round(disc[1] - 55 * px))
    assert C.disc_path_meets(pose, mot[State.ROLL2], 5.0, [below], 10 * px)
    assert not C.disc_path_meets(pose, mot[State.ROLL2], 5.0, [above], 10 * px)
    # STRAIGHT: 0.3 m/s on; a disc 1 m ahead is met in 5 s, not in 2 s
    ahead = [(round(disc[0] + 100 * px), round(disc[1]))]
    assert C.disc_path_meets(pose, mot[State.STRAIGHT], 5.0, ahead, 10 * px)
    assert not C.disc_path_meets(pose, mot[State.STRAIGHT], 2.0, ahead, 10 * px)
    assert not C.disc_path_meets(pose, mot[State.STRAIGHT], 5.0, [], 10 * px)
    # a horizon without bound (a blind robot with no timeout) is cut at BLIND_PATH_MAX_S: 18 m straight on
    far = [(round(disc[0] + 1700 * px), round(disc[1]))]
    farther = [(round(disc[0] + 1900 * px), round(disc[1]))]
    assert C.disc_path_meets(pose, mot[State.STRAIGHT], math.inf, far, 10 * px)
    assert not C.disc_path_meets(pose, mot[State.STRAIGHT], math.inf, farther, 10 * px)


def test_the_hold_guard_reads_the_own_pose_and_the_other_robots_discs_from_the_memory():
    from rain_twin.tmote.escape import motion_on
    from rain_twin.tmote.motor_stub import GRP_RADII_TABLE
    mot = motion_on(GRP_RADII_TABLE)
    px = units.PX_PER_CM
    # another robot's disc 80 cm ahead of this one's: STRAIGHT blind for 5 s (1.5 m) overlaps it
    # (closer than 2(R_C+R_s) = 50 cm, the thesis's touching distance), HOLD does not
    disc_y = round(240 - units.R_C_CM * px)
    coac = _blind_coac((2, round(300 + 80 * px), disc_y))
    assert coac.blind_drive_overlaps(State.STRAIGHT, 5.0, mot)
    assert not coac.blind_drive_overlaps(State.HOLD, 5.0, mot)
    assert not coac.blind_drive_overlaps(State.HALT, 5.0, mot)
    assert not coac.blind_drive_overlaps(State.STRAIGHT, 1.0, mot)        # 30 cm on: 50 cm short
    assert not _blind_coac().blind_drive_overlaps(State.STRAIGHT, 5.0, mot)   # nobody recognised
