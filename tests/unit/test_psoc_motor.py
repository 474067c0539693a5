"""PSoC_MOTOR (A.2.3): command handling, the PID against hand sums, a static-plant step."""

from __future__ import annotations

import math

import pytest

from rain_twin.psoc import psoc_motor as pm
from rain_twin.psoc.psoc_motor import PsocMotor
from rain_twin.core.protocol import MotorCommand, MsgType

from fakes import FakeRegs, FakeTimer

FWD, REV, COAST, BRAKE = (True, False), (False, True), (False, False), (True, True)


def make(**kw):
    regs, timer = FakeRegs(), FakeTimer()
    return PsocMotor(regs, timer, **kw), regs, timer


def remote(dxv, sxv) -> bytes:
    return MotorCommand(MsgType.REMOTE, dxv, sxv).encode()


STOP = MotorCommand(MsgType.STOP).encode()
GO = MotorCommand(MsgType.GO).encode()


# --- main() and the I2C commands ------------------------------------------------------
def test_power_on_state():
    m, regs, timer = make()
    assert regs.pins == {"DX": COAST, "SX": COAST}
    assert regs.duty == {"DX": 0, "SX": 0}
    assert m.engine_on == 0 and not timer.running
    assert m.DX.MisuraEncoder == 2 and m.SX.MisuraEncoderOld == 2    # as main() sets them
    assert m.on_read(3) == bytes((0x05, 0x06, 0x07))
    assert m.on_read(4) == bytes((0x05, 0x06, 0x07, 0xFF))


def test_remote_nonzero_starts_both_zero_stops():
    m, regs, timer = make()                             # the C as printed
    m.on_write(remote(80, 40))
    assert (m.DX.RifVel, m.SX.RifVel) == (800, 400)
    assert timer.running and timer.starts == 1 and m.engine_on == 1
    regs.counts = {"DX": 500, "SX": 300}
    m.Timer_interrupt()
    assert regs.duty["DX"] > 0
    regs.counts = {"DX": 37, "SX": 11}                  # edges counted since the last sample
    m.on_write(remote(0, 0))
    assert not timer.running and m.engine_on == 0
    assert regs.pins == {"DX": COAST, "SX": COAST}
    assert regs.duty == {"DX": 0, "SX": 0}
    assert m.DX.IntegraleErrore == 0 and m.DX.u == 0 and m.DX.MisuraEncoder == 2
    assert regs.counts == {"DX": 0, "SX": 0}            # MisuraEncoder1 = MisuraEncoder2 = 0


def test_remote_while_running_only_changes_the_reference():
    m, regs, timer = make()
    m.on_write(remote(80, 80))
    regs.counts = {"DX": 400, "SX": 400}
    m.Timer_interrupt()
    integral = m.DX.IntegraleErrore
    m.on_write(remote(30, 0))                           # one wheel zero: still running
    assert timer.starts == 1 and timer.running
    assert (m.DX.RifVel, m.SX.RifVel) == (300, 0)
    assert m.DX.IntegraleErrore == integral


def test_remote_zero_while_stopped_does_nothing():
    m, regs, timer = make()
    m.on_write(remote(0, 0))
    assert timer.starts == 0 and timer.stops == 0 and m.engine_on == 0


def test_stop_resets_and_stops():
    m, regs, timer = make()
    m.on_write(remote(80, 80))
    regs.counts = {"DX": 300, "SX": 200}
    m.Timer_interrupt()
    regs.counts = {"DX": 5, "SX": 5}
    m.on_write(STOP)
    assert not timer.running
    assert regs.pins == {"DX": COAST, "SX": COAST}
    assert regs.duty == {"DX": 0, "SX": 0}
    for w in (m.DX, m.SX):
        assert w.IntegraleErrore == 0 and w.u == 0 and w.tmp == 0
        assert w.MisuraEncoder == 2 and w.MisuraEncoderOld == 2
    assert regs.counts == {"DX": 0, "SX": 0}
    # As the C: STOP leaves engine_on (and the references) alone.
    assert m.engine_on == 1 and m.DX.RifVel == 800
    m.on_write(remote(80, 80))
    assert not timer.running                            # the C's latent bug, kept
    m.on_write(remote(0, 0))
    m.on_write(remote(80, 80))
    assert timer.running


def test_go_resets_everything_and_starts():
    m, regs, timer = make()
    m.on_write(remote(50, 50))
    regs.counts = {"DX": 100, "SX": 900}
    m.Timer_interrupt()
    m.on_write(GO)
    assert timer.running and timer.starts == 2
    for w in (m.DX, m.SX):
        assert (w.Errore, w.ErroreOld, w.ProporzionaleErrore, w.DerivataErrore, w.IntegraleErrore) == (0, 0, 0, 0, 0)
        assert w.u == 0 and w.MisuraEncoder == 2
    assert m.DX.RifVel == 500                           # GO keeps the reference


def test_unknown_type_brakes_and_stops_timer():
    m, regs, timer = make()
    m.on_write(remote(80, 80))
    m.on_write(bytes((0x7D, 0x55, 0x7E)))
    assert regs.pins == {"DX": BRAKE, "SX": BRAKE}
    assert not timer.running


def test_frames_are_switched_on_byte_1_without_checking_start_byte():
    m, regs, timer = make()
    m.on_write(bytes((0x00, MsgType.REMOTE, 20, 30, 0x00)))
    assert (m.DX.RifVel, m.SX.RifVel) == (200, 300) and timer.running
    assert m.nonconforming == 1 and m.rejected == 0


def test_short_remote_uses_stale_abbuffer_bytes():
    m, regs, timer = make()
    m.on_write(remote(20, 30))
    m.on_write(bytes((0x7D, MsgType.REMOTE)))           # no speed bytes: abBuffer[2:4] still 20, 30
    assert (m.DX.RifVel, m.SX.RifVel) == (200, 300)
    assert m.nonconforming == 1


@pytest.mark.parametrize("frame", [b"", b"\x7d", None, 7])
def test_frames_without_type_byte_are_counted_and_ignored(frame):
    m, regs, timer = make()
    m.on_write(frame)
    assert m.rejected == 1
    assert timer.starts == 0 and timer.stops == 0


# --- Integra ----------------------------------------------------------------------------
def test_pid_two_samples_by_hand():
    m, regs, timer = make(kp=0.05, ki=0.1, kd=0.02)
    m.on_write(remote(80, 50))                          # refs 800, 500
    # sample 1: DX e = 800: P = 40, I = 0.1*(800+0)/2 = 40, D = 0.02*800 = 16 -> u = 96
    #           SX e = 500-100 = 400: P = 20, I = 20, D = 8 -> u = 48
    regs.counts = {"DX": 0, "SX": 100}
    m.Timer_interrupt()
    assert m.DX.u == pytest.approx(96) and regs.duty["DX"] == 96
    assert m.SX.u == pytest.approx(48) and regs.duty["SX"] == 48
    assert regs.pins == {"DX": FWD, "SX": FWD}
    # sample 2: DX e = 200: P = 10, I = 40 + 0.1*(200+800)/2 = 90, D = 0.02*(200-800) = -12 -> 88
    #           SX e = -53: P = -2.65, I = 20 + 0.1*(-53+400)/2 = 37.35, D = 0.02*(-453) = -9.06
    #           u = 25.64 -> (BYTE) 25
    regs.counts = {"DX": 600, "SX": 553}
    m.Timer_interrupt()
    assert m.DX.IntegraleErrore == pytest.approx(90)
    assert m.DX.DerivataErrore == pytest.approx(-12)
    assert regs.duty["DX"] == 88
    assert m.SX.ProporzionaleErrore == pytest.approx(-2.65)
    assert m.SX.IntegraleErrore == pytest.approx(37.35)
    assert m.SX.u == pytest.approx(25.64)
    assert regs.duty["SX"] == 25
    assert m.SX.ErroreOld == -53 and m.SX.MisuraEncoderOld == 553


def test_positive_saturation_at_255():
    m, regs, timer = make(kp=1.0, ki=0.0, kd=0.0)
    m.on_write(remote(100, 100))
    m.Timer_interrupt()                                 # u = 1000
    assert m.DX.u == 255 and regs.duty["DX"] == 255 and regs.pins["DX"] == FWD


def test_anti_windup_bound_under_long_saturated_error():
    m, regs, timer = make()
    m.on_write(remote(80, 0))
    for _ in range(200):                                # wheel blocked: 0 ticks for 20 s
        regs.counts = {"DX": 0, "SX": 0}
        m.Timer_interrupt()
        assert abs(m.DX.IntegraleErrore) <= pm.INTEGRAL_LIMIT
    assert m.DX.IntegraleErrore == pm.INTEGRAL_LIMIT
    assert regs.duty["DX"] == 255
    # and the negative side
    m2, regs2, _ = make()
    m2.on_write(remote(1, 0))
    for _ in range(200):
        regs2.counts = {"DX": 2000, "SX": 0}
        m2.Timer_interrupt()
    assert m2.DX.IntegraleErrore == -pm.INTEGRAL_LIMIT


def test_negative_u_sets_reverse_pins():
    m, regs, timer = make(kp=0.05, ki=0.1)              # the C as printed, easy sums
    m.on_write(remote(10, 0))
    regs.counts = {"DX": 100, "SX": 100}
    # DX: e = 0 -> u = 0 -> coast; SX: e = -100: P = -5, I = -5 -> u = -10
    m.Timer_interrupt()
    assert regs.pins["SX"] == REV and regs.duty["SX"] == 10
    assert m.SX.u == pytest.approx(10) and m.SX.u_raw == pytest.approx(-10)


def test_u_zero_coasts():
    m, regs, timer = make()                             # the C as printed
    m.on_write(GO)
    m.Timer_interrupt()                                 # refs 0, ticks 0: e = 0, u == 0
    assert regs.pins == {"DX": COAST, "SX": COAST}
    assert regs.duty == {"DX": 0, "SX": 0}


def test_negative_saturation_is_the_twins_deviation():
    m, regs, timer = make(kp=1.0, ki=0.0, kd=0.0)
    m.on_write(remote(1, 1))
    regs.counts = {"DX": 1000, "SX": 0}
    m.Timer_interrupt()                                 # u = -990: the C would store (BYTE)990 = 222
    assert regs.pins["DX"] == REV and regs.duty["DX"] == 255


# --- a sampled plant: the physics twin's wheel seen once per 100 ms ------------------
# From hardware/motor.py's figures (docs/design/plant.md): steady ticks per sample
# G * (duty - D0) with G = 7.2 ticks per duty count and a dead band D0 = 18.6 counts (the
# gearbox's dry friction over the stall torque, motor.DEAD_BAND_DUTY); between samples the
# speed relaxes to it with the mechanical time constant 0.12 s, so it keeps
# A = exp(-0.1/0.12) = 0.43 of its distance per sample, and a sample's mean lies
# (tau/T)(1 - A) = 0.68 of the way back.
PLANT_G, PLANT_D0, PLANT_TAU = 7.2, 18.6, 0.12
PLANT_A = math.exp(-0.1 / PLANT_TAU)
PLANT_LAG = (PLANT_TAU / 0.1) * (1 - PLANT_A)


def run_plant(m, regs, samples, gain=PLANT_G, deadband=PLANT_D0, held=None):
    """Drive both wheels for ``samples`` timer periods; return the DX tick counts seen.

    ``regs.signed`` gets each sample's signed ticks; the encoder (``regs.counts``) gets
    their magnitude only, as one DigInv channel does. ``held`` ({side: ticks per sample})
    holds a wheel at that signed speed whatever the motor does (something pushing it).
    """
    seen = []
    speed = getattr(regs, "speed", {"DX": 0.0, "SX": 0.0})
    regs.speed = speed
    for _ in range(samples):
        for side in ("DX", "SX"):
            sign = {FWD: 1, REV: -1}.get(regs.pins[side], 0)
            target = sign * gain * max(0.0, regs.duty[side] - deadband)
            if sign == 0 or target == 0:      # coast or inside the dead band: friction stops it
                target = 0.0
            ticks = target + (speed[side] - target) * PLANT_LAG
            speed[side] = target + (speed[side] - target) * PLANT_A
            if held and side in held:
                ticks = speed[side] = held[side]
            regs.counts[side] += round(abs(ticks))      # one DigInv channel: no direction
            regs.signed[side].append(ticks)
        seen.append(regs.counts["DX"])
        m.Timer_interrupt()
    return seen


@pytest.mark.parametrize("gain", [5.0, 7.2, 9.4])        # nominal and +-30 %
def test_step_to_800_settles_in_1s_without_overshoot(gain):
    m, regs, timer = make()
    m.on_write(remote(80, 80))
    ticks = run_plant(m, regs, 40, gain=gain)
    target = 800
    assert max(ticks) < 1.15 * target                                   # overshoot < 15 %
    assert all(abs(t - target) <= 0.03 * target for t in ticks[12:])    # settled by 1.2 s
    tail = ticks[20:]
    assert abs(sum(tail) / len(tail) - target) <= gain                  # within one duty step


def test_reference_to_zero_decays_without_reversing():
    # Magnitude-only encoders make a sign crossing a runaway (reverse drive reads as
    # positive speed, so the error keeps pushing backwards). The chosen gains stop the
    # wheel before the integral has wound far below zero, and the gearbox's dead band
    # (its dry friction) swallows what is left: the stopped wheel stays a pivot.
    m, regs, timer = make()                             # the C as printed
    m.on_write(remote(80, 80))
    run_plant(m, regs, 30)
    regs.pin_log.clear()
    m.on_write(remote(80, 0))                            # HOLD: left wheel to zero
    run_plant(m, regs, 40)
    assert regs.duty["SX"] < PLANT_D0                    # whatever it asks, friction holds
    assert all(abs(t) < 0.5 for t in regs.signed["SX"][-20:])   # no edge: stopped, and stays
    assert all(t >= 0 for t in regs.signed["SX"])


def test_zero_reference_wheel_is_braked_in_the_twin():
    """The opt-in deviation: with a direction-less encoder a zero reference is held by braking."""
    m, regs, timer = make(zero_reference_brake=True)
    m.on_write(remote(80, 80))
    run_plant(m, regs, 30)
    regs.pin_log.clear()
    m.on_write(remote(80, 0))                            # HOLD: left wheel to zero
    run_plant(m, regs, 40)
    assert ("SX", REV) not in regs.pin_log
    assert regs.pin_log[-1] == ("SX", (True, True)) or ("SX", (True, True)) in regs.pin_log
    assert m.SX.IntegraleErrore == 0.0 and m.SX.tmp == 0


def _restart_after_a_coast(m, regs):
    """Cruise, stop (REMOTE 0,0), coast 3000 edges with the loop off, restart at 60/60."""
    m.on_write(remote(80, 80))
    run_plant(m, regs, 30)
    m.on_write(remote(0, 0))                             # GOAL_REACHED / HALT: loop off, bridge open
    regs.counts = {"DX": 3000, "SX": 3000}               # the wheels coast ~0.9 s, ~20 cm
    regs.pin_log.clear()
    m.on_write(remote(60, 60))                           # the COAC drives again
    return run_plant(m, regs, 20)


def test_a_restart_after_a_coast_counts_only_the_new_edges():
    """The opt-in deviation: the C's first sample after a start would hold the coast's edges."""
    m, regs, _timer = make(clear_counters_on_start=True)
    ticks = _restart_after_a_coast(m, regs)
    assert ("DX", REV) not in regs.pin_log and ("SX", REV) not in regs.pin_log
    assert all(t >= 0 for t in regs.signed["DX"][30:])
    assert abs(ticks[-1] - 600) <= 0.02 * 600


def test_the_c_runs_away_in_reverse_after_a_coast():
    """Why: e = 600 - 3000 saturates u in reverse, and a reversed wheel reads as speed."""
    m, regs, _timer = make()                             # the C as printed
    _restart_after_a_coast(m, regs)
    assert ("DX", REV) in regs.pin_log
    assert regs.signed["DX"][-1] < -600                  # locked in full reverse


def test_remote_zero_zero_brakes_both_wheels_in_the_twin():
    """The opt-in deviation: both references zero are held by braking, not by coasting."""
    m, regs, timer = make(brake_on_zero_remote=True)
    m.on_write(remote(80, 80))
    run_plant(m, regs, 10)
    m.on_write(remote(0, 0))
    assert not timer.running and m.engine_on == 0
    assert regs.pins == {"DX": BRAKE, "SX": BRAKE}
    assert regs.duty == {"DX": 0, "SX": 0}


def test_a_negative_output_brakes_instead_of_reversing_in_the_twin():
    """The opt-in deviation: without a reverse drive the coast's edges cannot lock the wheels
    (here with the C's counters, which keep them: only the output stage differs)."""
    m, regs, _timer = make(reverse_output_brake=True)
    ticks = _restart_after_a_coast(m, regs)
    assert ("DX", REV) not in regs.pin_log and ("SX", REV) not in regs.pin_log
    assert ("DX", BRAKE) in regs.pin_log                 # e = 600 - 3000: braked, not reversed
    assert all(t >= 0 for t in regs.signed["DX"][30:])
    assert abs(ticks[-1] - 600) <= 0.02 * 600


def _pushed_back(m, regs):
    """ROLL2's slow wheel (270 ticks) held turning backwards at 1000 edges per sample for 0.5 s
    (another robot pushing it: roundabout, 8 robots, twin profile, seed 3, robot 8 at 20 s)
    while the loop runs, then let go."""
    m.on_write(remote(27, 60))
    run_plant(m, regs, 20)
    regs.pin_log.clear()
    run_plant(m, regs, 5, held={"DX": -1000.0})
    return run_plant(m, regs, 20)


def test_a_wheel_pushed_backwards_runs_away_in_the_c():
    """Why the output brake: a backward wheel faster than its reference reads as too much speed."""
    m, regs, _timer = make(zero_reference_brake=True, clear_counters_on_start=True, brake_on_zero_remote=True)
    _pushed_back(m, regs)
    assert ("DX", REV) in regs.pin_log and regs.duty["DX"] == pm.U_MAX
    assert regs.signed["DX"][-1] < -1600                 # the three brakes do not help: locked in full reverse


def test_a_wheel_pushed_backwards_recovers_with_the_output_brake():
    m, regs, _timer = make(reverse_output_brake=True)
    ticks = _pushed_back(m, regs)
    assert ("DX", REV) not in regs.pin_log
    assert ("DX", BRAKE) in regs.pin_log
    assert regs.signed["DX"][-1] > 0 and abs(ticks[-1] - 270) <= 0.03 * 270
