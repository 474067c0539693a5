"""The little of Contiki the TMote programs need: protothreads as Python generators.

A Contiki process is a protothread: a function that runs until it blocks and then
gives the CPU back. The twin writes the TMote code (A.1.1-A.1.3) as generator
functions. Whatever takes simulated time -- an I2C transfer clocking its bits, a busy
wait ``for(nop=0;nop<10000;nop++);`` -- is a ``yield Wait(seconds)``; a caller runs a
callee's bus work with ``result = yield from callee(...)``. The generator's return
value is what the C returns through its out-pointer (``COAC_start(&command)``).

Who resumes the generator decides what time is: the TMote's CPU
(:mod:`rain_twin.hardware.tmote`) resumes it from the scheduler after each ``Wait``;
:class:`ProcessClock` does it on its own virtual clock, for tests without physics.
This module imports nothing of the project.
"""

from __future__ import annotations

from collections.abc import Generator
from dataclasses import dataclass
from typing import Any, TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class Wait:
    """What a process yields to let ``seconds`` of simulated time pass (busy or on a bus)."""

    seconds: float

    def __post_init__(self) -> None:
        if not self.seconds >= 0.0:  # also rejects NaN
            raise ValueError(f"Wait needs a non-negative duration, got {self.seconds!r}")


#: A TMote routine: yields :class:`Wait`, returns its result.
Process = Generator[Wait, None, T]


class ProcessClock:
    """A virtual clock that runs processes to completion, advancing by each ``Wait``.

    ``clock()`` is the current time (give it to an ``I2CBus`` as its clock); ``run(gen)``
    drives a process and returns its result. For firmware tests without the scheduler.
    """

    def __init__(self, t0: float = 0.0) -> None:
        self.t = float(t0)
        self.waits: list[float] = []

    def __call__(self) -> float:
        return self.t

    def run(self, process: Generator[Wait, None, Any]) -> Any:
        try:
            while True:
                wait = next(process)
                if not isinstance(wait, Wait):
                    raise TypeError(f"a process must yield Wait, got {wait!r}")
                self.waits.append(wait.seconds)
                self.t += wait.seconds
        except StopIteration as stop:
            return stop.value
