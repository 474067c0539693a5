"""PSoC_APF (A.2.2): conversion, the IR round robin with its lag, the APF against hand sums."""

from __future__ import annotations

import math

import pytest

from rain_twin.psoc import psoc_apf as apf
from rain_twin.psoc.psoc_apf import PsocApf, adc_to_volts, ir_byte, ir_distance_cm
from rain_twin.core.protocol import ApfReply, ApfRequest, State

from fakes import FakeAdc


def dist_of(code: int) -> float:
    return ir_distance_cm(adc_to_volts(code))


def request(sx, sy, theta, gx, gy) -> bytes:
    return ApfRequest(sx, sy, theta, gx, gy).encode()


# --- conversion -------------------------------------------------------------------------
def test_adc_to_volts_spans_0_to_5v():
    assert adc_to_volts(-1024) == 0.0
    assert adc_to_volts(0) == 2.5
    assert adc_to_volts(512) == 3.75


def test_sensor_fit_by_hand():
    # V = 2.5: 7426*e^(-21.73) + 48.43*e^(-1.74925) = 2.7e-6 + 48.43*0.17390 = 8.4222 cm
    assert ir_distance_cm(2.5) == pytest.approx(7426 * math.exp(-8.692 * 2.5) + 48.43 * math.exp(-0.6997 * 2.5))
    assert ir_distance_cm(2.5) == pytest.approx(8.4222, abs=1e-3)
    # V = 1.0: 7426*e^(-8.692) + 48.43*e^(-0.6997) = 1.2472 + 24.0492 = 25.296 cm
    assert ir_distance_cm(1.0) == pytest.approx(25.296, abs=1e-2)


def test_ir_byte_scale_and_saturation():
    assert ir_byte(10.0) == 51            # 10*255/50
    assert ir_byte(15.0) == 76            # 76.5 truncated, as (BYTE)tmp
    assert ir_byte(49.99) == 254
    assert ir_byte(50.0) == 255           # tmp == 255 is not > 255: stored as 255
    assert ir_byte(50.01) == 255
    assert ir_byte(7474.0) == 255         # ADC at -1024: "nothing within range"
    assert ir_byte(0.0) == 0


def test_ir_byte_is_monotonic_in_distance_and_in_adc_code():
    dists = [0.1 * i for i in range(0, 1000)]
    bytes_ = [ir_byte(d) for d in dists]
    assert all(a <= b for a, b in zip(bytes_, bytes_[1:]))
    assert all(b == 255 for d, b in zip(dists, bytes_) if d >= 50.0)
    # higher voltage = closer: the byte never grows with the ADC code
    codes = range(apf.ADC_MIN, apf.ADC_MAX + 1)
    by_code = [ir_byte(dist_of(c)) for c in codes]
    assert all(a >= b for a, b in zip(by_code, by_code[1:]))
    assert by_code[0] == 255 and by_code[-1] < 50


# --- the round robin --------------------------------------------------------------------
def test_starts_with_s1_selected_and_buffer_at_255():
    adc = FakeAdc()
    p = PsocApf(adc)
    assert adc.selects == [apf.S1]
    assert p.on_read(6) == bytes([255] * 6)


def test_round_robin_order_lag_and_refresh_once_every_five():
    # Every read returns a new code (distance shrinking 14 cm -> 5 cm), so every byte
    # written identifies the read it came from.
    adc = FakeAdc(code=lambda ch, n: -300 + 20 * n)
    p = PsocApf(adc)
    expected = bytearray([255] * 6)
    for t in range(1, 31):                       # interrupt number, 1-based
        p.PWM_interrupt()
        j = t % 5                                # index written at interrupt t: S2,S3,S4,S5,S1,...
        if t <= 4:
            value = 0                            # dist_exp[] starts at 0 (power-on, as the C)
        else:
            ch, code = adc.reads[t - 5]          # the read taken at interrupt t-4
            assert ch == j
            value = ir_byte(dist_of(code))
        expected[j] = value
        assert p.outBuffer == expected, f"after interrupt {t}"
        assert adc.selected == t % 5             # next sensor powered and routed
    # reads went S1,S2,S3,S4,S5,S1,...
    assert [ch for ch, _ in adc.reads] == [i % 5 for i in range(30)]
    # the bytes really changed each round (the check above is not vacuous)
    assert len({b for b in expected[:5]}) == 5


def test_round_robin_settles_on_each_sensor_distance():
    codes = {0: -1024, 1: 400, 2: 0, 3: -200, 4: 200}   # S1 clear, S2..S5 at various ranges
    p = PsocApf(FakeAdc(code=lambda ch, n: codes[ch]))
    for _ in range(10):
        p.PWM_interrupt()
    assert list(p.outBuffer[:5]) == [ir_byte(dist_of(codes[i])) for i in range(5)]
    assert p.outBuffer[0] == 255
    assert p.mux == 0


def test_pwm_period_constant():
    assert apf.PWM_PERIOD_S == 0.067
    assert 5 * apf.PWM_PERIOD_S == pytest.approx(0.335)


# --- the APF, computed by hand -----------------------------------------------------------
# With all bytes 255 and theta = 0 the repulsion sums, truncating the int fields after
# every sensor (K_i/255 = 17.647, 18.627, 19.608, 20.588, 21.569):
#   S1 dir -90 : x = int(0)            = 0,   y = int(-17.647)        = -17
#   S2 dir -135: x = int(0 - 13.171)   = -13, y = int(-17 - 13.171)   = -30
#   S3 dir -180: x = int(-13 - 19.608) = -32, y = -30
#   S4 dir +135: x = int(-32 - 14.558) = -46, y = int(-30 + 14.558)   = -15
#   S5 dir +90 : x = -46,                     y = int(-15 + 21.569)   = 6
# (one truncation at the end would give x = -47: the per-step truncation is the C's).
FREE_REPULSION = (-46, 6)


def test_free_space_repulsion_baseline_truncates_per_sensor():
    p = PsocApf(FakeAdc())
    p.on_write(request(100, 100, 0, 300, 100))
    assert p.last.repulsion == FREE_REPULSION


def test_goal_ahead_is_straight():
    p = PsocApf(FakeAdc())
    p.on_write(request(100, 100, 0, 300, 100))        # F_att = (200, 0)
    assert p.last.attraction == (200, 0)
    assert p.last.total == (154, 6)                   # angle 2.23 deg
    assert p.last.pVett == pytest.approx(-math.sin(math.atan2(6, 154)))
    assert p.last.pScal == pytest.approx(math.cos(math.atan2(6, 154)))
    assert p.state == State.STRAIGHT
    assert ApfReply.decode(p.on_read(6)) == ApfReply((255,) * 5, State.STRAIGHT)


def test_goal_behind_is_roll2():
    p = PsocApf(FakeAdc())
    p.on_write(request(300, 100, 0, 100, 100))        # F_att = (-200, 0)
    assert p.last.total == (-246, 6)                  # angle = pi - 0.0244
    # pVett = -sin(a) = -0.0244 < 0, pScal = cos(a) = -0.9997 <= 0 -> ROLL2
    assert p.last.pVett == pytest.approx(-0.02438, abs=1e-4)
    assert p.last.pScal < 0
    assert p.state == State.ROLL2


def test_heading_rotates_the_repulsion_with_the_robot():
    # theta = 90 (facing +Y, firmware frame), goal ahead: repulsion (-46, 6) rotated by
    # +90 becomes about (-6, -46); the decision is still STRAIGHT.
    p = PsocApf(FakeAdc())
    p.on_write(request(100, 100, 90, 100, 300))
    rx, ry = p.last.repulsion
    assert abs(rx - (-6)) <= 1 and abs(ry - (-46)) <= 1
    assert p.state == State.STRAIGHT


# One sensor sees an obstacle, the others read free space (byte 255); the robot at (100, 100)
# faces 0 deg with its goal at (200, 100): F_att = (100, 0). With theta = 0, pVett and pScal are
# minus the sine and the cosine of the total's angle.
@pytest.mark.parametrize("sensor, cm, repulsion, total, state", [
    # S3 byte = ir_byte(15) = 76: 5000/76 = 65.789.
    #   S1: (0, -17); S2: (-13, -30); S3: x = int(-13 - 65.789) = -78; S4: (-92, -15); S5: (-92, 6)
    # total = (100 - 92, 6) = (8, 6): angle 36.87 deg, pVett = -0.6 < -0.5, pScal = 0.8 -> ROLL2
    pytest.param(apf.S3, 15.0, (-92, 6), (8, 6), State.ROLL2, id="in_front_at_15cm_is_roll2"),
    # S5 (-90 deg, the reserved-disc side) at 15 cm: 5500/76 = 72.368, y = int(-15 + 72.368) = 57.
    # x: -46 + 72.368*cos(pi/2), and cos(pi/2) is 6.1e-17 in double, so the sum is
    # -45.999999999999996 and truncates to -45 (the C's int store at an exact integer
    # flips on one ulp; the PSoC's float32 would give -46 -- within the twin's fidelity).
    # total = (55, 57): angle 46.03 deg, pVett = -0.720 < -0.5, pScal = 0.694 -> ROLL2
    # (ROLL2 drives the left wheel only: theta grows, away from S5).
    pytest.param(apf.S5, 15.0, (-45, 57), (55, 57), State.ROLL2, id="on_s5_disc_side_turns_away_roll2"),
    # S1 (+90 deg) byte 51: 4500/51 = 88.235
    #   S1: (0, -88); S2: (-13, int(-101.171) = -101); S3: (-32, -101);
    #   S4: (-46, int(-86.442) = -86); S5: (-46, int(-64.431) = -64)
    # total = (54, -64): angle -49.84 deg, pVett = 64/83.74 = +0.7643 > 0.5 -> not STRAIGHT, not ROLL2 -> HOLD
    pytest.param(apf.S1, 10.0, (-46, -64), (54, -64), State.HOLD, id="on_s1_at_10cm_is_hold"),
])
def test_obstacle(sensor, cm, repulsion, total, state):
    p = PsocApf(FakeAdc())
    p.outBuffer[sensor] = ir_byte(cm)
    p.on_write(request(100, 100, 0, 200, 100))
    assert p.last.repulsion == repulsion
    assert p.last.total == total
    norm = math.hypot(*total)
    assert p.last.pVett == pytest.approx(-total[1] / norm)
    assert p.last.pScal == pytest.approx(total[0] / norm)
    assert p.state == state


def test_k_grows_towards_s5_the_disc_side():
    assert list(apf.K_DEFAULT) == sorted(apf.K_DEFAULT)
    assert apf.K5 > apf.K1
    # same obstacle distance: the S4 side (disc side) reacts where the S2 side does not
    left, right = PsocApf(FakeAdc()), PsocApf(FakeAdc())
    left.outBuffer[apf.S2] = ir_byte(20.0)
    right.outBuffer[apf.S4] = ir_byte(20.0)
    left.on_write(request(100, 100, 0, 200, 100))
    right.on_write(request(100, 100, 0, 200, 100))
    assert left.state == State.STRAIGHT
    assert right.state == State.ROLL2


@pytest.mark.parametrize("goal_cm", [0, 5, 30, 100, 150, 240])
def test_free_space_goal_ahead_is_straight_at_any_distance(goal_cm):
    p = PsocApf(FakeAdc())
    p.on_write(request(300, 300, 0, 300 + goal_cm, 300))
    expected = State.STRAIGHT if goal_cm else State.ROLL2   # goal_cm = 0: repulsion alone, (-46, 6)
    assert p.state == expected


def test_min_attraction_rescales_with_int_truncation():
    p = PsocApf(FakeAdc())
    p.on_write(request(100, 100, 0, 101, 101))        # (1, 1): 100/sqrt(2) = 70.71 -> 70
    assert p.last.attraction == (70, 70)
    p.on_write(request(100, 100, 0, 99, 98))          # (-1, -2): -44.72, -89.44 -> toward zero
    assert p.last.attraction == (-44, -89)
    p.on_write(request(100, 100, 0, 103, 104))        # (3, 4): exactly (60, 80)
    assert p.last.attraction == (60, 80)
    p.on_write(request(100, 100, 0, 250, 100))        # 150 >= MIN_ATTRACTION: unchanged
    assert p.last.attraction == (150, 0)


def test_zero_attraction_does_not_divide_by_zero():
    p = PsocApf(FakeAdc())
    p.on_write(request(100, 100, 0, 100, 100))
    assert p.last.attraction == (0, 0)
    assert p.last.total == FREE_REPULSION


def test_zero_ir_byte_is_guarded_as_one():
    p, q = PsocApf(FakeAdc()), PsocApf(FakeAdc())
    p.outBuffer[apf.S3] = 0
    q.outBuffer[apf.S3] = 1
    p.on_write(request(100, 100, 0, 200, 100))
    q.on_write(request(100, 100, 0, 200, 100))
    assert p.last.repulsion == q.last.repulsion


def test_ir_measured_once_every_byte_comes_from_its_own_reading():
    # Every sensor sees the same thing (a code no initial value equals): a byte holds a reading
    # exactly when it equals that reading's byte; ir_measured must say so from the first
    # interrupt after which all five do, and not one interrupt before.
    code = -200
    reading = ir_byte(dist_of(code))
    assert reading not in (0, 255)
    p = PsocApf(FakeAdc(code=lambda ch, n: code))
    first_all = None
    for t in range(1, 16):
        assert p.ir_measured == (first_all is not None)
        p.PWM_interrupt()
        if first_all is None and list(p.outBuffer[:5]) == [reading] * 5:
            first_all = t
    assert first_all == apf.IR_BYTES_MEASURED_AFTER
    assert p.ir_measured


def test_power_on_transient_zero_bytes_do_not_crash():
    p = PsocApf(FakeAdc(code=lambda ch, n: -1024))
    p.PWM_interrupt()
    assert p.outBuffer[apf.S2] == 0                   # dist_exp[1] was still 0
    p.on_write(request(100, 100, 0, 200, 100))
    assert p.state in set(State)


# --- I2C face -----------------------------------------------------------------------------
@pytest.mark.parametrize("frame", [b"", b"\x00" * 9, b"\x00" * 11, None, "ten chars!", 3.5, 10])
def test_bad_frames_are_counted_not_raised(frame):
    p = PsocApf(FakeAdc())
    p.on_write(frame)
    assert p.rejected == 1
    assert p.requests == 0
    assert p.last is None
    assert p.state == 255


def test_on_read_layout_and_padding():
    p = PsocApf(FakeAdc())
    p.outBuffer[:5] = bytes([10, 20, 30, 40, 50])
    p.on_write(request(100, 100, 0, 300, 100))
    reply = ApfReply.decode(p.on_read(6))
    assert reply.ir == (10, 20, 30, 40, 50)
    assert reply.state == p.state
    assert p.on_read(3) == bytes([10, 20, 30])
    assert p.on_read(8)[6:] == b"\xff\xff"
