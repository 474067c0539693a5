"""The simulated-time scheduler: integer rates, events, batched stepping, determinism."""

from __future__ import annotations

import mujoco
import pytest

from rain_twin.world.assembly import RobotSpec, compile_world
from rain_twin.sim.scheduler import RateError, Scheduler
from rain_twin.world.assembly import mujoco_scheduler


@pytest.fixture
def sched():
    world = compile_world([RobotSpec(1, 0.0, 0.0)])
    s = mujoco_scheduler(world.model, world.data)
    s.world_data = world.data
    return s


def test_firmware_rates_are_integer_step_multiples(sched):
    log = []
    sched.every(0.100, lambda: log.append(("pid", sched.step)), name="pid")
    sched.every(0.067, lambda: log.append(("ir", sched.step)), name="ir")
    sched.run_until(0.7)
    assert [s for k, s in log if k == "pid"] == [100, 200, 300, 400, 500, 600, 700]
    assert [s for k, s in log if k == "ir"] == [67 * k for k in range(1, 11)]
    assert sched.step == 700 and sched.now == pytest.approx(0.7)
    assert sched.world_data.time == pytest.approx(0.7)       # MuJoCo stepped as far


def test_non_integer_ratio_is_an_error(sched):
    with pytest.raises(RateError, match="0.0675 s is not an integer multiple"):
        sched.every(0.0675, lambda: None, name="bad")
    with pytest.raises(RateError):
        sched.at(0.0005, lambda: None, name="bad")


def test_one_shot_events_and_order(sched):
    log = []
    sched.at(0.2, lambda: log.append("a"), name="a", priority=1)
    sched.at(0.2, lambda: log.append("b"), name="b", priority=0)
    sched.at(0.1, lambda: log.append("c"), name="c")
    ev = sched.at(0.15, lambda: log.append("never"), name="d")
    ev.cancel()
    sched.run_until(1.0)
    assert log == ["c", "b", "a"]
    assert sched.tasks_run == 3          # the cancelled one never ran


def test_steps_in_batches_between_due_tasks(sched, monkeypatch):
    calls = []
    real = mujoco.mj_step
    monkeypatch.setattr(mujoco, "mj_step", lambda m, d, nstep=1: (calls.append(nstep), real(m, d, nstep=nstep)))
    sched.every(0.1, lambda: None, name="pid")
    sched.run_until(1.0)
    assert calls == [100] * 10     # ten Python calls for 1000 physics steps


def test_should_stop_ends_early(sched):
    sched.every(0.1, lambda: None, name="pid")
    sched.run_until(5.0, should_stop=lambda: sched.now >= 0.3)
    assert sched.step == 300


def test_after_rounds_up_to_a_whole_step(sched):
    seen = []
    sched.after(0.0023, lambda: seen.append(sched.step), name="late")
    sched.run_until(0.01)
    assert seen == [3]


def test_a_fractional_period_runs_at_the_nearest_step_when_asked(sched):
    """``nearest_step``: a 30 Hz task on the 1 ms step runs 30 times a second, each run at the step
    nearest k / 30 s (33 or 34 steps apart, never drifting); without it the period is an error."""
    from rain_twin.core import units
    steps = []
    sched.every(1 / 30, lambda: steps.append(sched.step), name="cam", phase_s=0.5, nearest_step=True)
    sched.run_until(1.5)
    assert steps == [500 + round(k * 1000 / 30) for k in range(31)]
    assert {b - a for a, b in zip(steps, steps[1:])} == {33, 34}
    with pytest.raises(RateError):
        sched.every(1 / 7, lambda: None, name="cam7")
    # the arenas' timestep is the one the scenario checks its times against
    assert sched.timestep == units.PHYSICS_TIMESTEP_S


def test_step_after_at_step_and_next_run_step():
    sched = Scheduler(0.001, lambda n: None)
    sched.run_until(0.005)
    assert sched.step_after(0.0025) == 8 and sched.step_after(0.003) == 8 and sched.step_after(0.0) == 5
    assert sched.after(0.0025, lambda: None, name="x").next_step == sched.step_after(0.0025)
    ran = []
    sched.at_step(7, lambda: ran.append(sched.step), name="at")
    with pytest.raises(RateError, match="in the past"):
        sched.at_step(4, lambda: None, name="late")
    seen = []
    periodic = sched.every(0.004, lambda: seen.append(sched.next_run_step(periodic)), name="p")
    once = sched.after(0.001, lambda: None, name="once")
    assert sched.next_run_step(periodic) == 9 and sched.next_run_step(once) == 6
    sched.run_until(0.014)
    assert ran == [7] and seen == [13, 17]              # while it runs: its run after this one
    assert sched.next_run_step(once) is None             # a one-shot that ran
    periodic.cancel()
    assert sched.next_run_step(periodic) is None
