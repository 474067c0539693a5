"""PSoC hardware timers on simulated time (Timer_Integrazione, the APF's PWM8 interrupt).

``start()`` restarts the period from now, ``stop()`` cancels; while running, the ISR is
called every ``period_s`` by the scheduler. The period must be an integer number of
physics steps (the scheduler checks it).
"""

from __future__ import annotations

from typing import Callable

from rain_twin.sim.scheduler import Scheduler, Task, steps_for


class SchedulerTimer:
    """A periodic interrupt source that firmware starts and stops (IntegrationTimer protocol)."""

    def __init__(self, scheduler: Scheduler, period_s: float, isr: Callable[[], None] | None = None,
                 *, name: str, priority: int = 0) -> None:
        self.scheduler = scheduler
        self.period_s = period_s
        self.isr = isr
        self.name = name
        self.priority = priority
        self._task: Task | None = None
        # fail at construction, not at the first start(), if the period is not a step multiple
        steps_for(period_s, scheduler.timestep, f"period of timer {name!r}")

    @property
    def running(self) -> bool:
        return self._task is not None

    def start(self) -> None:
        self.stop()
        if self.isr is None:
            raise RuntimeError(f"timer {self.name!r} started before its ISR was attached")
        self._task = self.scheduler.every(self.period_s, self.isr, name=self.name, priority=self.priority)

    def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            self._task = None
