"""The twin's task and sensing on their own: arrival, events and faults without a twin, contact
sampling on a compiled world without a scheduler's run."""

from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from rain_twin.core import names
from rain_twin.core.protocol import Localization, MsgType, State
from rain_twin.engine import task as task_mod
from rain_twin.engine.sensing import CONTACT_REPEAT_S, ContactSensor
from rain_twin.engine.task import GOAL_THRESHOLD_M, STOP_AFTER_GOAL_S, STOPPED_SPEED_M_S, ScenarioFaults, Task
from rain_twin.scenario import schema
from rain_twin.sim.scheduler import Scheduler

POSE_DT_S = 0.02        # the twin's pose period (engine.twin.POSE_PERIOD_S)


def _feed(task: Task, poses, t0: float, n: int) -> float:
    """``n`` pose samples POSE_DT_S apart from ``t0``; ``poses(t)`` gives {id: pose}. Returns the next time."""
    t = t0
    for _ in range(n):
        task.after_poses(t, poses(t))
        t = round(t + POSE_DT_S, 9)
    return t


def test_arrival_needs_goal_reached_on_the_goal_and_still_for_the_hold():
    sc = schema.load("clean_run")
    (r,) = sc.robots
    robot = SimpleNamespace(last_command=None)
    task = Task(sc, {r.robot_id: robot}, np.random.default_rng(0))
    gx, gy = task.goals[r.robot_id]
    at_goal = lambda t: {r.robot_id: (gx + 0.5 * GOAL_THRESHOLD_M, gy, 0.3)}   # noqa: E731

    t = _feed(task, at_goal, 0.0, 100)
    assert not task.arrived                            # on the goal, still, but no GOAL_REACHED yet
    robot.last_command = State.GOAL_REACHED
    # the streak's first step starts at the sample before GOAL_REACHED: it lasts the hold after
    # hold_samples more samples
    hold_samples = round(STOP_AFTER_GOAL_S / POSE_DT_S)
    t = _feed(task, at_goal, t, hold_samples - 1)
    assert not task.arrived and not task.done(t)
    t = _feed(task, at_goal, t, 1)
    assert task.arrived and task.done(t)

    # one step faster than "stopped" ends the streak; it starts again from the next still step
    creep = STOPPED_SPEED_M_S * POSE_DT_S * 1.5
    t = _feed(task, lambda t: {r.robot_id: (gx + 0.5 * GOAL_THRESHOLD_M - creep, gy, 0.3)}, t, 1)
    assert not task.arrived
    far = lambda t: {r.robot_id: (gx + 2 * GOAL_THRESHOLD_M, gy, 0.3)}   # noqa: E731
    t = _feed(task, far, t, 2 * hold_samples)
    assert not task.arrived                            # still and GOAL_REACHED, but off the goal
    assert task.done(sc.duration_s) and not task.done(sc.duration_s - 0.01)


def test_arrival_reads_the_hold_when_polled(monkeypatch):
    """benchmarks/check_goals.py lengthens the hold by setting the module's STOP_AFTER_GOAL_S."""
    sc = schema.load("clean_run")
    (r,) = sc.robots
    task = Task(sc, {r.robot_id: SimpleNamespace(last_command=State.GOAL_REACHED)}, np.random.default_rng(0))
    pose = {r.robot_id: (*task.goals[r.robot_id], 0.0)}
    _feed(task, lambda t: pose, 0.0, round(STOP_AFTER_GOAL_S / POSE_DT_S) + 2)
    assert task.arrived
    monkeypatch.setattr(task_mod, "STOP_AFTER_GOAL_S", 10 * STOP_AFTER_GOAL_S)
    assert not task.arrived


def test_events_rebind_at_their_times_and_the_policy_coac_at_once():
    events = (schema.EventConfig(2.5, "rebind", 2, "grp_obstacle"), schema.EventConfig(1.0, "rebind", 1, "grp_apf"))
    sc = replace(schema.load("two_agents_grp_apf"), coac="apf_only", events=events)
    assert [r.robot_id for r in sc.robots] == [1, 2]
    scheduler = Scheduler(0.001, lambda n: None)
    calls = []
    twin = SimpleNamespace(scheduler=scheduler, rebind=lambda rid, coac: calls.append((scheduler.now, rid, coac)))
    task = Task(sc, {1: None, 2: None}, np.random.default_rng(0))
    task.start_events(twin)
    assert calls == [(0.0, 1, "apf_only"), (0.0, 2, "apf_only")]
    scheduler.run_until(5.0)
    assert calls[2:] == [(pytest.approx(1.0), 1, "grp_apf"), (pytest.approx(2.5), 2, "grp_obstacle")]


def test_the_default_coac_is_not_rebound():
    sc = schema.load("clean_run")
    calls = []
    twin = SimpleNamespace(scheduler=Scheduler(0.001, lambda n: None), rebind=lambda *a: calls.append(a))
    Task(sc, {r.robot_id: None for r in sc.robots}, np.random.default_rng(0)).start_events(twin)
    assert calls == []


def test_faults_drop_localisations_and_never_goals():
    sc = replace(schema.load("clean_run"), localization_dropout=1.0)
    faults = ScenarioFaults(sc, np.random.default_rng(0))
    told = []
    twin = SimpleNamespace(fault=told.append)
    status = Localization.from_world_pose(1, 0.1, 0.2, 0.0).encode()
    goal = Localization.from_world_pose(1, 0.1, 0.2, 0.0, MsgType.FINAL_STATUS).encode()
    assert faults.on_send(twin, status) is False and faults.on_send(twin, goal) is True
    assert told == [{"kind": "localization_dropout", "robot_id": 1, "detail": {}}]


def test_contacts_begin_repeat_and_end():
    from rain_twin.world.assembly import Obstacle, RobotSpec, compile_world
    import mujoco

    # the block's face 1 cm inside the chassis' front (x = +7 cm): a contact at the initial state
    world = compile_world([RobotSpec(1, 0.0, 0.0, 0.0)],
                          [Obstacle("block", names.CHASSIS_LENGTH_M / 2 - 0.01 + 0.05, 0.0, 0.10, 0.30)])
    clock = SimpleNamespace(now=0.0)
    told = []
    sensor = ContactSensor(world, clock, [1], lambda rid, other, force: told.append((clock.now, rid, other, force)))
    sensor.sample()
    assert len(told) >= 1 and all(rid == 1 and "block" in other and f > 0 for _, rid, other, f in told)
    begun = len(told)
    assert sensor.current[1] and all("block" in g for g in sensor.current[1])
    clock.now = CONTACT_REPEAT_S / 2
    sensor.sample()
    assert len(told) == begun                          # continuing: not told again before the repeat
    clock.now = CONTACT_REPEAT_S + 0.01
    sensor.sample()
    assert len(told) == 2 * begun                      # re-told every CONTACT_REPEAT_S
    m, d = world.model, world.data
    d.qpos[m.jnt_qposadr[m.joint(names.robot_root_joint(1)).id]] = -0.5     # away from the block
    mujoco.mj_forward(m, d)
    clock.now += 0.01
    sensor.sample()
    assert [f for *_, f in told[2 * begun:]] == [0.0] * begun and sensor.current == {1: ()}
    sensor.sample()
    assert len(told) == 3 * begun                      # nothing touches, nothing ends
    assert math.isfinite(sum(f for *_, f in told))
