"""The whole robot on the physics twin: datagrams from the true pose -> TMote -> I2C -> PSoCs -> wheels.

A perfect localiser (:class:`TruthLocaliser`) broadcasts ``Localization.from_world_pose`` of
each robot at 10 Hz on the radio, goals as FINAL_STATUS first. Measured numbers are
printed (``pytest -s``) and recorded in docs/design/firmware.md, the TMote side.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rain_twin.core import units
from rain_twin.tmote.motor_stub import V_HOLD
from rain_twin.hardware.radio import RadioMedium
from rain_twin.core.protocol import State
from rain_twin.world.assembly import RobotSpec, compile_world
from rain_twin.engine.robot import (
    COAC_APF_ONLY,
    Robot,
    TruthLocaliser,
    disc_centre_world,
)
from rain_twin.world.assembly import mujoco_scheduler

DISC_TOUCH_M = 2 * units.RESERVED_RADIUS_CM / 100          # 2 (R_C + R_s) = 0.5 m



class Scene:
    """Robots on open floor, a radio, a truth localiser at 10 Hz; goals sent before the first status."""

    def __init__(self, specs, goals, *, seed=1, loss=0.0, touch_margin_cm=0.0, localise=True,
                 wheel_table="thesis", coac_cycle_on="every_status"):
        self.world = compile_world(specs, arena="open_floor")
        self.sched = mujoco_scheduler(self.world.model, self.world.data)
        root = np.random.default_rng(np.random.SeedSequence(seed))
        radio_rng, *robot_rngs = root.spawn(1 + len(specs))
        self.radio = RadioMedium(self.sched, seed=radio_rng)
        self.robots = {s.robot_id: Robot(self.world, self.sched, s.robot_id, rng=rng, radio=self.radio,
                                         loss=loss, touch_margin_cm=touch_margin_cm, wheel_table=wheel_table,
                                         coac_cycle_on=coac_cycle_on)
                       for s, rng in zip(specs, robot_rngs)}
        self.goals = goals
        if localise:
            self.localiser = TruthLocaliser(self.world, self.sched, self.radio, goals=goals, phase_s=0.5)
            for t in (0.2, 0.3, 0.4):                 # repeated: the radio may lose one
                self.sched.at(t, self.localiser.send_goals, name="goals")

    def arrived(self) -> bool:
        return all(r.last_command == State.GOAL_REACHED for r in self.robots.values())

    def run(self, t_end, until_arrived=True):
        self.sched.run_until(t_end, self.arrived if until_arrived else None)
        return self.sched.now

    def goal_distance(self, rid) -> float:
        x, y, _ = self.world.pose(rid)
        return math.hypot(x - self.goals[rid][0], y - self.goals[rid][1])


START = RobotSpec(1, -0.6, -0.45, 0.0)
GOAL = {1: (0.6, 0.45, 0.0)}               # 1.5 m away, on the diagonal of the camera's floor


def test_one_robot_reaches_a_goal_1p5_m_away():
    scene = Scene([START], GOAL, loss=0.05)
    t = scene.run(30.0)
    r = scene.robots[1]
    d = scene.goal_distance(1)
    print(f"\none robot, 1.5 m, 5 % loss: GOAL_REACHED at t = {t:.2f} s "
          f"({t - 0.5:.2f} s after the first localisation), {d * 100:.1f} cm from the goal; "
          f"{r.process.counters.cycles} COAC cycles, radio lost {r.receiver.stats.lost}")
    assert r.last_command == State.GOAL_REACHED
    assert t < 15.0
    assert d < 0.15                      # goalThreshold 10 cm + coasting after the 0/0 REMOTE
    assert r.process.counters.malformed == 0 and r.tmote.counters.overflow == 0
    assert r.bus.nacks == 0
    # every cycle wrote the C's frames: APF 10 B, GRP 14 B (no neighbours), reads 6 and 1, motor 5
    sizes = {(rec.addr, rec.rw, len(rec.data)) for rec in r.i2c_records}
    assert sizes == {(0x10, "w", 13), (0x11, "w", 10), (0x10, "w", 14), (0x11, "r", 6),
                     (0x10, "r", 1), (0x12, "w", 5)}


def test_rebinding_the_coac_mid_run_keeps_the_robot_driving():
    scene = Scene([START], GOAL)
    r = scene.robots[1]
    events = []
    scene.sched.at(2.0, lambda: events.append(r.rebind_coac(COAC_APF_ONLY)), name="rebind")
    scene.sched.at(3.0, lambda: events.append(r.rebind_coac("cac")), name="rebind back")
    positions = {}
    for t in (1.95, 2.95, 3.95):
        scene.sched.at(t, lambda t=t: positions.__setitem__(t, scene.world.pose(1)[:2]), name="probe")
    t_end = scene.run(30.0)
    (ev1, ev2) = events
    assert (ev1.kind, ev1.time, ev1.previous, ev1.component) == ("rebind", 2.0, "cac", COAC_APF_ONLY)
    assert (ev2.kind, ev2.time, ev2.component) == ("rebind", 3.0, "cac")
    assert ev1 in r.runtime.events and ev2 in r.runtime.events
    # the APF-only COAC ran for about 10 localisations, then the full one again
    assert 8 <= r.coacs[COAC_APF_ONLY].cycles <= 11
    assert r.coacs["cac"].cycles > 20
    # it kept moving across both rebinds and still arrived
    step1 = math.dist(positions[1.95], positions[2.95])
    step2 = math.dist(positions[2.95], positions[3.95])
    print(f"\nrebind at 2.0 s and 3.0 s: moved {step1:.2f} m and {step2:.2f} m in the next second; "
          f"arrived at {t_end:.2f} s")
    assert step1 > 0.15 and step2 > 0.15
    assert r.last_command == State.GOAL_REACHED and scene.goal_distance(1) < 0.15


def _command(robot: Robot, state: int) -> None:
    """Have the TMote run commandToMotor(state) alone (no localisation)."""
    robot.tmote.handler = lambda _payload: robot.motor_stub.commandToMotor(state)
    robot.tmote.receive(b"cmd")


def _turn(state, t_cmd=1.0, t_end=3.0, wheel_table="thesis"):
    scene = Scene([RobotSpec(1, 0.0, 0.0, 0.0)], {}, localise=False, wheel_table=wheel_table)
    r = scene.robots[1]
    scene.sched.at(0.1, lambda: _command(r, State.STRAIGHT), name="go")
    scene.sched.at(t_cmd, lambda: _command(r, state), name="turn")
    rows = []
    scene.sched.every(0.01, lambda: rows.append((scene.sched.now, *scene.world.pose(1),
                                                  *disc_centre_world(*scene.world.pose(1)),
                                                  r.motor.SX.MisuraEncoder)), name="log")
    scene.run(t_end, until_arrived=False)
    return np.array(rows), t_cmd


def test_the_reserved_disc_is_on_the_side_hold_turns_to_and_roll_turns_away():
    """The frames (docs/design/plant.md): HOLD turns toward the disc, ROLL (and ROLL2) away from it (world frame)."""
    rows, t_cmd = _turn(State.HOLD, t_end=1.5)
    before = rows[rows[:, 0] < t_cmd][-1]
    x, y, th, cx, cy = before[1:6]
    # disc centre 15 cm to the robot's physical left (units.py: the mirrored firmware frame)
    left = -math.sin(th) * (cx - x) + math.cos(th) * (cy - y)
    assert left == pytest.approx(0.15, abs=0.002)
    dth = {}
    for state in (State.HOLD, State.ROLL, State.ROLL2):
        rows, t_cmd = _turn(state, t_end=1.4)
        after = rows[rows[:, 0] > t_cmd]
        dth[state] = math.remainder(after[-1, 3] - after[0, 3], math.tau)
    assert dth[State.HOLD] > 0.2           # counter-clockwise: toward the disc (left)
    assert dth[State.ROLL] < -0.05         # clockwise: away from it
    assert dth[State.ROLL2] < -0.2


def _hold_drift():
    rows, t_cmd = _turn(State.HOLD, t_cmd=1.0, t_end=5.0)
    hold = rows[rows[:, 0] >= t_cmd]
    c0 = hold[0, 4:6]
    drift = np.hypot(*(hold[:, 4:6] - c0).T)
    settled = hold[hold[:, 0] >= t_cmd + 1.0]
    centre = settled[:, 4:6].mean(axis=0)
    radius = float(np.hypot(*(settled[:, 4:6] - centre).T).mean())
    yaw = np.unwrap(settled[:, 3])
    rate = float((yaw[-1] - yaw[0]) / (settled[-1, 0] - settled[0, 0]))
    left_ticks = float(np.abs(settled[:, 6]).max())
    return float(drift.max()), radius, rate, left_ticks


def test_hold_disc_drift_is_measured():
    drift, radius, rate, left_ticks = _hold_drift()
    pivot = units.R_C_CM / 100 - 0.0575       # ideal pivot on the left wheel: 9.25 cm circle
    ideal_rate = units.ticks_per_sample_to_mps(V_HOLD * units.SPEED_BYTE_TICKS) / 0.115
    print(f"\nHOLD from cruise: disc centre drifts up to {drift * 100:.1f} cm from where HOLD began; "
          f"it circles with radius {radius * 100:.1f} cm at {rate:.2f} rad/s (ideal pivot on the "
          f"stopped left wheel: {pivot * 100:.2f} cm, {ideal_rate:.2f} rad/s; theory: 0 cm); "
          f"left wheel up to {left_ticks:.0f} ticks/100 ms")
    assert rate > 0                            # counter-clockwise, toward the disc
    assert drift < DISC_TOUCH_M                # never more than the touching distance


def test_hold_pivots_on_the_stopped_left_wheel():
    drift, radius, _rate, left_ticks = _hold_drift()
    assert left_ticks < 60                     # the SX = 0 wheel stays (nearly) still
    assert radius == pytest.approx(0.0925, abs=0.02)
    assert drift < 2 * 0.0925 + 0.03


CROSSING = [RobotSpec(1, -0.65, -0.45, math.atan2(0.9, 1.3)), RobotSpec(2, 0.65, -0.45, math.atan2(0.9, -1.3))]
CROSSING_GOALS = {1: (0.65, 0.45, 0.0), 2: (-0.65, 0.45, 0.0)}
# Touching below 2(R_C+R_s) + 40 cm: covers the reaction delay at 10 Hz (docs/design/firmware.md, the TMote side)
CROSSING_TOUCH_MARGIN_CM = 40.0


def _crossing(margin_cm, coac_cycle_on="every_status"):
    scene = Scene(CROSSING, CROSSING_GOALS, touch_margin_cm=margin_cm, coac_cycle_on=coac_cycle_on)
    stats = {"disc": math.inf, "body": math.inf, "grp_engaged": False, "contacts": 0}
    model, data = scene.world.model, scene.world.data

    def monitor():
        for con in data.contact[:data.ncon]:
            r1, r2 = model.body_rootid[model.geom_bodyid[[con.geom1, con.geom2]]]
            stats["contacts"] += bool(r1 and r2 and r1 != r2)
        d = math.dist(*(disc_centre_world(*scene.world.pose(i)) for i in (1, 2)))
        b = math.dist(*(scene.world.pose(i)[:2] for i in (1, 2)))
        stats["disc"], stats["body"] = min(stats["disc"], d), min(stats["body"], b)
        stats["grp_engaged"] |= any(r.coac_memory.neighbours for r in scene.robots.values())
    scene.sched.every(0.01, monitor, name="monitor")
    t = scene.run(40.0)
    print(f"\ncrossing, touch margin {margin_cm:.0f} cm: min disc-centre distance {stats['disc']:.3f} m "
          f"(2(R_C+R_s) = {DISC_TOUCH_M} m), min robot distance {stats['body']:.3f} m "
          f"({stats['contacts']} robot-robot contact samples), "
          f"{'both arrived' if scene.arrived() else 'not arrived'} at {t:.1f} s; RX FIFO drops "
          f"{[r.tmote.counters.overflow for r in scene.robots.values()]}")
    return scene, stats


def test_two_robots_crossing_use_the_grp_and_overlap_their_discs_without_a_margin():
    """The thesis configuration (no margin): the GRP engages, but the reserved discs overlap.

    That is why the twin adds a margin. (Without it the two can also brush: since a stop
    brakes instead of coasting -- PSoC_MOTOR deviation 9 -- they end HALTed face to face
    after 0.24 s of contact while both hold; coasting, they had drifted apart by luck.)
    """
    scene, stats = _crossing(0.0)
    assert stats["grp_engaged"]
    assert any(cmd == State.HOLD and r.coac.last is not None
               for r in scene.robots.values() for _, cmd in r.commands)
    assert stats["disc"] < DISC_TOUCH_M


def test_two_robots_crossing_keep_their_reserved_discs_apart():
    """With the twin's choices (the margin, a COAC cycle on the robot's own status only).

    pisa.c's 77 ms cycle on every status overloads each TMote with two robots at 10 Hz
    (docs/design/firmware.md: a third of its own datagrams dropped), and the discs then come to 0.486 m."""
    scene, stats = _crossing(CROSSING_TOUCH_MARGIN_CM, coac_cycle_on="own_status")
    assert stats["disc"] >= DISC_TOUCH_M
    assert scene.arrived()


def _turn_radius(state, wheel_table):
    """Turning radius (m) and yaw rate of a state, 1..4 s after it began, from cruise."""
    rows, t_cmd = _turn(state, t_cmd=1.0, t_end=4.0, wheel_table=wheel_table)
    settled = rows[rows[:, 0] >= t_cmd + 1.0]
    speed = np.hypot(*np.diff(settled[:, 1:3], axis=0).T).sum() / (settled[-1, 0] - settled[0, 0])
    yaw = np.unwrap(settled[:, 3])
    rate = (yaw[-1] - yaw[0]) / (settled[-1, 0] - settled[0, 0])
    return float(speed / abs(rate)), float(rate), settled[:, 4:6]


def test_grp_radii_table_turns_on_the_theory_radii_and_hold_keeps_the_disc_still():
    """The opt-in table (a listed deviation): HOLD and ROLL2 on R_C, ROLL on R_C + R_s."""
    r_c, r_roll = units.R_C_CM / 100, units.RESERVED_RADIUS_CM / 100
    radius, rate, disc = _turn_radius(State.HOLD, "grp_radii")
    assert radius == pytest.approx(r_c, abs=0.01) and rate > 0
    assert float(np.hypot(*(disc - disc.mean(axis=0)).T).max()) < 0.01   # the disc centre stays put
    radius, rate, _ = _turn_radius(State.ROLL2, "grp_radii")
    assert radius == pytest.approx(r_c, abs=0.01) and rate < 0
    radius, rate, _ = _turn_radius(State.ROLL, "grp_radii")
    assert radius == pytest.approx(r_roll, abs=0.01) and rate < 0
    # the thesis table pivots on a wheel instead: track/2
    assert _turn_radius(State.HOLD, "thesis")[0] == pytest.approx(0.0575, abs=0.01)
