"""The RAiN2 MJCF twin: compiles clean, is named, has the thesis's size, drives and turns."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from rain_twin.core import names, units
from rain_twin.hardware import motor
from rain_twin.hardware.motor import Bridge, WheelDrive
from rain_twin.world.assembly import Obstacle, RobotSpec, compile_world

OBJ_TYPES = {
    "body": (mujoco.mjtObj.mjOBJ_BODY, "nbody"),
    "joint": (mujoco.mjtObj.mjOBJ_JOINT, "njnt"),
    "site": (mujoco.mjtObj.mjOBJ_SITE, "nsite"),
    "actuator": (mujoco.mjtObj.mjOBJ_ACTUATOR, "nu"),
    "sensor": (mujoco.mjtObj.mjOBJ_SENSOR, "nsensor"),
    "camera": (mujoco.mjtObj.mjOBJ_CAMERA, "ncam"),
    "geom": (mujoco.mjtObj.mjOBJ_GEOM, "ngeom"),
}


def drive(world, duty_left: float, duty_right: float, seconds: float) -> None:
    """Open loop: both H-bridges forward/reverse at the given signed duty fractions."""
    for rid in world.robot_ids:
        wd = WheelDrive.attach(world.model, world.data, rid)
        for side, duty in (("SX", duty_left), ("DX", duty_right)):
            wd.write_pins(side, duty > 0, duty < 0)
            wd.write_pulse_width(side, round(abs(duty) * motor.PWM_LEVELS))
    mujoco.mj_step(world.model, world.data, nstep=round(seconds / world.timestep))


@pytest.fixture
def lab_world():
    return compile_world(
        [RobotSpec(i, -0.6 + 0.3 * i, -0.2 + 0.1 * i, 0.3 * i) for i in range(1, 5)],
        [Obstacle("box_a", 0.5, 0.3, 0.2, 0.1, 0.4)])


def test_compiles_drives_5s_without_warnings_or_nan(lab_world):
    d = lab_world.data
    drive(lab_world, 0.8, 0.6, 5.0)
    assert all(int(w.number) == 0 for w in d.warning), [
        (mujoco.mjtWarning(i).name, int(w.number)) for i, w in enumerate(d.warning) if w.number]
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
    assert np.all(np.isfinite(d.sensordata))


def test_every_element_is_named(lab_world):
    m = lab_world.model
    for kind, (objtype, count) in OBJ_TYPES.items():
        start = 1 if kind == "body" else 0   # body 0 is MuJoCo's world
        for i in range(start, getattr(m, count)):
            assert mujoco.mj_id2name(m, objtype, i), f"unnamed {kind} #{i}"


def test_chassis_is_14_by_13_by_8_cm(lab_world):
    m = lab_world.model
    size = 2 * m.geom_size[m.geom(names.robot(1, names.CHASSIS_GEOM)).id]
    np.testing.assert_allclose(size, [0.14, 0.13, 0.08], atol=0.002)


def test_xml_motor_constants_match_the_dc_motor_model(lab_world):
    m = lab_world.model
    aid = m.actuator(names.robot(1, names.MOTORS["left"])).id
    assert m.actuator_gainprm[aid, 0] == pytest.approx(motor.MOTOR_GAIN, rel=1e-4)
    assert -m.actuator_biasprm[aid, 2] == pytest.approx(motor.MOTOR_BACK_EMF, rel=1e-4)
    jid = m.joint(names.robot(1, names.WHEEL_JOINTS["left"])).id
    assert m.dof_armature[m.jnt_dofadr[jid]] == pytest.approx(motor.ARMATURE, rel=1e-4)
    assert m.dof_frictionloss[m.jnt_dofadr[jid]] == pytest.approx(motor.GEAR_FRICTION_NM, rel=1e-4)
    assert motor.NO_LOAD_SPEED_MPS > 1.5 * units.CRUISE_SPEED_MPS


def test_the_motor_reproduces_its_datasheet_and_the_thesis():
    """Pololu LP 6V 75:1 (datasheet Rev 2.0): stall torque and no-load speed at 6 V within 5 %;
    the thesis: 0.3 m/s (805 ticks / 100 ms) reachable at about half duty from 7.2 V."""
    stall_6v = motor.MOTOR_GAIN * 6.0 / motor.BATTERY_V - motor.GEAR_FRICTION_NM
    assert stall_6v == pytest.approx(motor.STALL_TORQUE_NM, rel=1e-6)
    no_load_6v = stall_6v / motor.MOTOR_BACK_EMF * 60 / (2 * math.pi)
    assert no_load_6v == pytest.approx(motor.NO_LOAD_RPM, rel=0.05)
    cruise = units.CRUISE_SPEED_MPS / units.WHEEL_RADIUS_M
    duty = (motor.MOTOR_BACK_EMF * cruise + motor.GEAR_FRICTION_NM) / motor.MOTOR_GAIN
    assert 0.4 < duty < 0.6


def test_full_duty_straight_line_is_fast_and_straight():
    world = compile_world([RobotSpec(1, -1.2, 0.0, 0.0)], arena="open_floor")
    x0, y0, th0 = world.pose(1)
    drive(world, 1.0, 1.0, 0.5)      # spin up
    xa, _, _ = world.pose(1)
    drive(world, 1.0, 1.0, 1.0)
    xb, _, _ = world.pose(1)
    assert xb - xa > 0.3, f"steady speed {xb - xa:.3f} m/s is not above 0.3 m/s"
    # keep going until 2 m travelled, then check the heading
    while world.pose(1)[0] - x0 < 2.0:
        drive(world, 1.0, 1.0, 0.1)
    x, y, th = world.pose(1)
    assert abs(math.degrees(th - th0)) < 2.0
    assert abs(y - y0) < 0.02


def test_opposite_duties_turn_in_place():
    world = compile_world([RobotSpec(1, 0.0, 0.0, 0.0)], arena="open_floor")
    drive(world, -0.6, 0.6, 1.0)
    x, y, th = world.pose(1)
    mujoco.mj_step(world.model, world.data)
    assert math.hypot(x, y) < 0.01, f"centre drifted {math.hypot(x, y):.4f} m"
    yaw_rate = world.data.qvel[5]
    assert yaw_rate > 2.0, f"yaw rate {yaw_rate:.2f} rad/s: not turning left (CCW)"


def test_coast_and_brake_differ():
    """Coast: the winding is open and the wheel rolls on; brake: back-EMF stops it sooner.

    Shorted, the winding's back-EMF torque stops the robot with the mechanical time constant
    (robot share + reflected rotor inertia) / MOTOR_BACK_EMF, about 0.14 s: after 0.2 s it
    keeps under a quarter of its speed, while coasting keeps most of it."""
    speeds = {}
    for mode in (Bridge.COAST, Bridge.BRAKE):
        world = compile_world([RobotSpec(1, -1.0, 0.0, 0.0)], arena="open_floor")
        drive(world, 1.0, 1.0, 1.0)
        wd = WheelDrive.attach(world.model, world.data, 1)
        for side in ("SX", "DX"):
            wd.write_pins(side, *mode.value)
        mujoco.mj_step(world.model, world.data, nstep=200)
        speeds[mode] = world.data.qvel[0]
    assert speeds[Bridge.BRAKE] < 0.5 * speeds[Bridge.COAST]
    assert speeds[Bridge.COAST] > 0.5


def test_encoder_counts_match_wheel_rotation_within_one_tick():
    world = compile_world([RobotSpec(1, -1.0, 0.0, 0.0)], arena="open_floor")
    drive(world, 0.5, 0.5, 0.5)
    wd = WheelDrive.attach(world.model, world.data, 1)
    enc = wd.encoders["DX"]
    a0 = enc.angle
    enc.read()
    mujoco.mj_step(world.model, world.data, nstep=1000)
    ticks = enc.read()
    expected = (enc.angle - a0) * units.TICKS_PER_RAD
    assert isinstance(ticks, int)
    assert abs(ticks - expected) <= 1.0
    assert ticks > 1000   # it really turned


def test_same_seed_same_trajectory():
    def run(seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        world = compile_world([RobotSpec(1, 0.0, 0.0, 0.0), RobotSpec(2, 0.4, 0.3, 2.0)])
        out = []
        for _ in range(20):
            drive(world, *rng.uniform(-1, 1, 2), 0.05)
            out.append(world.data.qpos.copy())
        return np.array(out)

    np.testing.assert_array_equal(run(7), run(7))
    assert not np.array_equal(run(7), run(8))


def test_a_reversal_plan_converges_at_the_chosen_step():
    """The convergence bound: halving the step by four moves a 2 s reversal plan by < 1 cm and < 3 deg.

    benchmarks/bench_convergence.py runs the same plan for 10 s (docs/design/plant.md, "Convergence").
    """
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    import bench_convergence as bc

    coarse = bc.run(bc.reversals, 2.0, None)
    fine = bc.run(bc.reversals, 2.0, coarse_step() / 4)
    d = bc.deviation(coarse, fine)
    assert d["path_cm"] > 10, "the plan must really move the robot"
    assert d["max_cm"] < 1.0 and d["max_deg"] < 3.0, d


def coarse_step() -> float:
    return compile_world([RobotSpec(1, 0.0, 0.0, 0.0)], arena="open_floor").timestep
