"""PSoC_MOTOR's PID on the physics twin: the step response, STOP and the unknown-type brake."""

from __future__ import annotations

import numpy as np

from rain_twin.psoc.psoc_motor import PsocMotor
from rain_twin.hardware.motor import Bridge, WheelDrive
from rain_twin.sim.timer import SchedulerTimer
from rain_twin.core.protocol import MotorCommand, MsgType
from rain_twin.core.units import PID_PERIOD_S
from rain_twin.world.assembly import RobotSpec, compile_world
from rain_twin.world.assembly import mujoco_scheduler

REF_BYTE = 80                       # V_STRAIGHT: 80 * 10 = 800 ticks per 100 ms


class Rig:
    """One robot on open floor with PSoC_MOTOR driving its wheels; logs every PID sample."""

    def __init__(self, **motor_kwargs) -> None:
        self.world = compile_world([RobotSpec(1, -1.5, 0.0, 0.0)], arena="open_floor")
        self.sched = mujoco_scheduler(self.world.model, self.world.data)
        self.wheels = WheelDrive.attach(self.world.model, self.world.data, 1)
        self.timer = SchedulerTimer(self.sched, PID_PERIOD_S, name="pid")
        self.psoc = PsocMotor(self.wheels, self.timer, **motor_kwargs)
        self.samples: list[tuple[float, int, int]] = []
        self.timer.isr = self._isr

    def _isr(self) -> None:
        self.psoc.Timer_interrupt()
        self.samples.append((self.sched.now, self.psoc.DX.MisuraEncoder, self.psoc.SX.MisuraEncoder))

    def send(self, frame: bytes) -> None:
        self.psoc.on_write(frame)

    def speed(self) -> float:
        return float(np.hypot(*self.world.data.qvel[:2]))


def test_step_to_800_ticks_settles_within_1s_without_overshoot_or_offset():
    rig = Rig()
    rig.send(MotorCommand(MsgType.REMOTE, REF_BYTE, REF_BYTE).encode())
    rig.sched.run_until(3.0)
    for wheel in (1, 2):
        y = np.array([s[wheel] for s in rig.samples], float)
        ref = REF_BYTE * 10
        overshoot = (y.max() - ref) / ref
        assert overshoot < 0.15, f"overshoot {overshoot:.1%}"
        # settled: every sample from t = 1 s on stays within 5 % of the reference
        t = np.array([s[0] for s in rig.samples])
        assert np.all(np.abs(y[t >= 1.0] - ref) <= 0.05 * ref)
        # no steady-state error: the last 10 samples average to the reference within 2 ticks
        assert abs(y[-10:].mean() - ref) <= 2.0
    assert 0.29 < rig.speed() < 0.31           # 800 ticks / 100 ms is the thesis's ~0.3 m/s


def _hold_from_cruise(**motor_kwargs) -> np.ndarray:
    """Cruise 2 s, then HOLD's wheel table (DX = 60, SX = 0) for 4 s; SX ticks per sample in HOLD."""
    rig = Rig(**motor_kwargs)
    rig.send(MotorCommand(MsgType.REMOTE, REF_BYTE, REF_BYTE).encode())
    rig.sched.run_until(2.0)
    rig.send(MotorCommand(MsgType.REMOTE, 60, 0).encode())
    rig.sched.run_until(6.0)
    return np.array([s[2] for s in rig.samples if s[0] > 2.0])


def test_the_c_as_printed_holds_the_zero_reference_wheel_still():
    """Direction-less encoders: the stopped wheel of HOLD must stop and stay stopped (a pivot),
    with no brake -- the gearbox's friction holds what is left of the integral (docs/design/plant.md)."""
    sx = _hold_from_cruise()
    assert sx[:10].sum() < 1500            # it stops within about a second ...
    assert np.all(sx[15:] <= 3)            # ... and stays stopped: no runaway into reverse


def test_integral_heavy_gains_run_the_stopped_wheel_away():
    """Why the gains matter: 0.05 / 0.1 winds the integral below the dead band while the wheel
    stops; the reversed wheel reads as speed and runs to full reverse."""
    sx = _hold_from_cruise(kp=0.05, ki=0.1)
    assert sx[-10:].min() > 1000


def test_stop_halts_and_resets():
    rig = Rig()
    rig.send(MotorCommand(MsgType.REMOTE, REF_BYTE, REF_BYTE).encode())
    rig.sched.run_until(1.5)
    rig.send(MotorCommand(MsgType.STOP).encode())
    assert not rig.timer.running
    assert all(b.state is Bridge.COAST and b.duty == 0 for b in rig.wheels.bridges.values())
    rig.sched.run_until(3.5)
    assert rig.speed() < 0.005


def test_unknown_type_brakes_harder_than_coasting():
    stops = {}
    for frame in (MotorCommand(MsgType.STOP).encode(), bytes((0x7D, 0x42, 0x7E))):
        rig = Rig()
        rig.send(MotorCommand(MsgType.REMOTE, REF_BYTE, REF_BYTE).encode())
        rig.sched.run_until(1.5)
        rig.send(frame)
        rig.sched.run_until(1.6)
        stops[frame[1]] = rig.speed()
        if frame[1] == 0x42:
            assert all(b.state is Bridge.BRAKE for b in rig.wheels.bridges.values())
            assert not rig.timer.running
    assert stops[0x42] < 0.5 * stops[MsgType.STOP]


def test_remote_zero_zero_stops_the_loop():
    rig = Rig()
    rig.send(MotorCommand(MsgType.REMOTE, REF_BYTE, REF_BYTE).encode())
    rig.sched.run_until(1.0)
    n = len(rig.samples)
    rig.send(MotorCommand(MsgType.REMOTE, 0, 0).encode())
    rig.sched.run_until(2.0)
    assert len(rig.samples) == n and not rig.timer.running


def test_pid_fires_on_100ms_multiples_of_the_timestep():
    rig = Rig()
    rig.sched.run_until(0.25)           # the timer starts when REMOTE arrives, at 250 ms
    rig.send(MotorCommand(MsgType.REMOTE, REF_BYTE, REF_BYTE).encode())
    rig.sched.run_until(1.0)
    steps = [round(t / rig.world.timestep) for t, *_ in rig.samples]
    assert steps == [350, 450, 550, 650, 750, 850, 950]
