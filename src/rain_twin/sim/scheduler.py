"""Simulated-time scheduler: firmware loops at their real rates, one-shot events, batched stepping.

Time is counted in physics steps (integers), never wall-clock time. A periodic task's
period must be an integer number of physics steps -- a non-integer ratio raises
:class:`RateError` at construction (dm_control's control/physics timestep check).
Between due tasks the scheduler advances the physics with one ``step(k)`` call (the world
gives ``mj_step(model, data, nstep=k)``: world.assembly.mujoco_scheduler), so there is no
Python per physics step when nothing is due. This module imports only core.units of the project
(the nanosecond clock) and nothing of MuJoCo.

Order is deterministic: tasks due on the same step run in (priority, creation order).
A callback runs *after* the physics has reached its step, and sees ``scheduler.now``.
"""

from __future__ import annotations

import heapq
import itertools
import math
from dataclasses import dataclass
from typing import Callable

from rain_twin.core import units

RATIO_TOLERANCE = 1e-9


class RateError(ValueError):
    """A period or time that is not an integer number of physics steps."""


# A heap entry is a plain tuple (step, priority, seq, task): tuples compare in C, and seq
# is unique, so the task itself is never compared (a dataclass with order=True costs a
# Python __lt__ per comparison, about 20 000 per simulated minute of one robot).
@dataclass(eq=False, slots=True)
class Task:
    """A scheduled callback; ``period_steps`` is 0 for a one-shot event."""

    name: str
    callback: Callable[[], None]
    period_steps: int
    priority: int
    next_step: int
    cancelled: bool = False
    runs: int = 0
    # a period of a fractional number of steps (``every(..., nearest_step=True)``): run k is at the
    # step nearest first_step + k * ratio, so the rate is exact over time and no run is more than
    # half a step from its exact time (0: a whole period_steps)
    ratio: float = 0.0
    first_step: int = 0

    def cancel(self) -> None:
        self.cancelled = True


def steps_for(seconds: float, timestep: float, what: str) -> int:
    """``seconds / timestep`` as an exact integer, or :class:`RateError` naming ``what``."""
    ratio = seconds / timestep
    n = round(ratio)
    if abs(ratio - n) > RATIO_TOLERANCE * max(1.0, abs(ratio)):
        raise RateError(f"{what}: {seconds} s is not an integer multiple of the physics "
                        f"timestep {timestep} s (ratio {ratio:.6f})")
    return n


class Scheduler:
    """Runs periodic tasks and one-shot events on simulated time, stepping the physics between them.

    ``timestep`` is the physics step (s); ``step(n)`` advances the physics by ``n`` steps.
    """

    def __init__(self, timestep: float, step: Callable[[int], None]) -> None:
        if not timestep > 0:
            raise RateError(f"physics timestep must be positive, got {timestep!r}")
        self._advance = step
        self.timestep = float(timestep)
        self.step = 0
        self._heap: list[tuple[int, int, int, Task]] = []
        self._seq = itertools.count()
        self.tasks_run = 0       # callbacks run so far (benchmarks/bench_loop.py: the cost per event)
        self._current: Task | None = None      # the task whose callback runs now

    @property
    def now(self) -> float:
        """Simulated time in seconds (step count x timestep, so it never drifts)."""
        return self.step * self.timestep

    @property
    def now_ns(self) -> int:
        """Simulated time in integer nanoseconds (MCAP log time)."""
        return units.s_to_ns(self.step * self.timestep)

    def _push(self, task: Task) -> Task:
        heapq.heappush(self._heap, (task.next_step, task.priority, next(self._seq), task))
        return task

    def every(self, period_s: float, callback: Callable[[], None], *, name: str,
              phase_s: float | None = None, priority: int = 0, nearest_step: bool = False) -> Task:
        """Run ``callback`` every ``period_s``; first at ``now + phase_s`` (default one period).

        A period that is not a whole number of steps raises :class:`RateError`, unless
        ``nearest_step``: then each run is at the step nearest its exact time (``1 / 30`` s on a
        1 ms step: 33 or 34 steps apart, 30 runs a second, none more than half a step off).
        """
        try:
            period = steps_for(period_s, self.timestep, f"period of task {name!r}")
            ratio = 0.0
        except RateError:
            if not (nearest_step and period_s / self.timestep >= 1.0):
                raise
            ratio = period_s / self.timestep
            period = round(ratio)
        if period <= 0:
            raise RateError(f"period of task {name!r} must be positive, got {period_s} s")
        phase = period if phase_s is None else steps_for(phase_s, self.timestep, f"phase of task {name!r}")
        return self._push(Task(name, callback, period, priority, self.step + phase, ratio=ratio,
                               first_step=self.step + phase))

    def at(self, t_s: float, callback: Callable[[], None], *, name: str, priority: int = 0) -> Task:
        """Run ``callback`` once at simulated time ``t_s`` (not in the past)."""
        step = steps_for(t_s, self.timestep, f"time of event {name!r}")
        if step < self.step:
            raise RateError(f"event {name!r} at {t_s} s is in the past (now {self.now} s)")
        return self._push(Task(name, callback, 0, priority, step))

    def at_step(self, step: int, callback: Callable[[], None], *, name: str, priority: int = 0) -> Task:
        """Run ``callback`` once on physics step ``step`` (not in the past)."""
        if step < self.step:
            raise RateError(f"event {name!r} at step {step} is in the past (now step {self.step})")
        return self._push(Task(name, callback, 0, priority, int(step)))

    def after(self, delay_s: float, callback: Callable[[], None], *, name: str,
              priority: int = 0) -> Task:
        """Run ``callback`` once, ``delay_s`` from now, rounded up to a whole physics step."""
        return self._push(Task(name, callback, 0, priority, self.step_after(delay_s)))

    def step_after(self, delay_s: float) -> int:
        """The step :meth:`after` puts an event ``delay_s`` from now on."""
        return self.step + max(0, math.ceil(delay_s / self.timestep - RATIO_TOLERANCE))

    def next_run_step(self, task: Task) -> int | None:
        """The step ``task`` runs on next (for a periodic task whose callback runs now, the step
        after this one), or None if it never runs again (cancelled, or a one-shot that ran)."""
        if task.cancelled:
            return None
        if task is self._current:
            if not task.period_steps:
                return None
            return (task.first_step + round(task.runs * task.ratio) if task.ratio    # as _run reschedules it
                    else task.next_step + task.period_steps)
        if not task.period_steps and task.runs:
            return None
        return task.next_step

    def run_until(self, t_s: float, should_stop: Callable[[], bool] | None = None) -> None:
        """Advance to simulated time ``t_s``, running due tasks in order.

        ``should_stop`` is polled after each batch of due tasks; when it returns True the
        run ends early (at a task boundary) -- used for Ctrl-C and goal-reached stops.
        """
        end = steps_for(t_s, self.timestep, "run_until time") if t_s >= 0 else 0
        try:
            self._run(end, should_stop)
        finally:
            self._current = None        # a callback that raised is not running any more

    def _run(self, end: int, should_stop: Callable[[], bool] | None) -> None:
        heap, pop = self._heap, heapq.heappop
        while True:
            while heap and heap[0][3].cancelled:
                pop(heap)
            nxt = heap[0][0] if heap else end
            target = min(nxt, end)
            if target > self.step:
                self._advance(target - self.step)
                self.step = target
            if not heap or heap[0][0] > end:
                return
            while heap and heap[0][0] == self.step:
                task = pop(heap)[3]
                if task.cancelled:
                    continue
                task.runs += 1
                self.tasks_run += 1
                self._current = task
                task.callback()
                self._current = None
                if task.period_steps and not task.cancelled:
                    task.next_step = (task.first_step + round(task.runs * task.ratio) if task.ratio
                                      else self.step + task.period_steps)
                    self._push(task)
            if should_stop is not None and should_stop():
                return
