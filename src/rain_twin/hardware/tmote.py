"""The TMote Sky's CPU and the CC2420's RX FIFO, for the TMote's main process.

The main process (firmware/main_process.py, A.1.3) is a Contiki process: a generator that
yields :class:`~rain_twin.sim.contiki.Wait` for the time its I2C transfers and busy waits
take. :class:`TMote` runs it on the scheduler: each ``Wait`` resumes it after that much
simulated time. The TMote keeps its own exact clock (I2C bit times and busy waits are not
whole physics steps), and resumes at the first step at or after it, so the rounding never
accumulates. While it is busy with one datagram, arriving frames wait in the CC2420's
128-byte RX FIFO (the process is not preempted, and the radio driver runs only when it
yields); a frame that does not fit is dropped, counted and told to ``on_drop``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Generator
from dataclasses import dataclass

from rain_twin.hardware.radio import psdu_bytes
from rain_twin.sim.contiki import Wait
from rain_twin.sim.scheduler import Scheduler

CC2420_RXFIFO_BYTES = 128     # CC2420 datasheet: 128-byte RX FIFO (length byte + MPDU per frame)


@dataclass
class TMoteCounters:
    frames: int = 0          # frames the radio delivered to this TMote
    queued: int = 0          # of those, waited in the RX FIFO because the process was busy
    overflow: int = 0        # dropped: the RX FIFO was full
    handled: int = 0         # handed to the process


class TMote:
    """The TMote Sky's CPU for the main process: runs ``handler(payload)`` processes one at a time."""

    def __init__(self, scheduler: Scheduler, handler: Callable[[bytes], Generator[Wait, None, None]] | None = None,
                 *, name: str = "tmote", rx_fifo_bytes: int = CC2420_RXFIFO_BYTES) -> None:
        self.scheduler = scheduler
        self.handler = handler
        self.name = name
        self.rx_fifo_bytes = rx_fifo_bytes
        self._fifo: deque[tuple[float, bytes]] = deque()
        self._fifo_used = 0
        self._gen: Generator[Wait, None, None] | None = None
        self._t = 0.0                       # exact process time while busy
        self.counters = TMoteCounters()
        self.busy_time = 0.0                # total simulated seconds spent in the process
        self.on_drop: list[Callable[[bytes], None]] = []   # a frame the full RX FIFO dropped

    @property
    def busy(self) -> bool:
        return self._gen is not None

    def time(self) -> float:
        """The TMote's exact clock: the process's time while it runs, else the scheduler's."""
        return self._t if self._gen is not None else self.scheduler.now

    def receive(self, payload: bytes) -> None:
        """Radio callback: a frame for this mote."""
        self.counters.frames += 1
        if self._gen is None:
            self._t = self.scheduler.now
            self._start(payload)
            return
        need = 1 + psdu_bytes(len(payload))
        if self._fifo_used + need > self.rx_fifo_bytes:
            self.counters.overflow += 1
            for hook in self.on_drop:
                hook(payload)
            return
        self.counters.queued += 1
        self._fifo.append((self.scheduler.now, payload))
        self._fifo_used += need

    def _start(self, payload: bytes) -> None:
        if self.handler is None:
            raise RuntimeError(f"{self.name}: no handler attached")
        self.counters.handled += 1
        self._gen = self.handler(payload)
        self._step()

    def _step(self) -> None:
        gen = self._gen
        assert gen is not None
        try:
            wait = next(gen)
        except StopIteration:
            self._gen = None
            self._next()
            return
        if not isinstance(wait, Wait):
            raise TypeError(f"{self.name}: a TMote process yielded {wait!r}, not Wait")
        self._t += wait.seconds
        self.busy_time += wait.seconds
        self.scheduler.after(max(0.0, self._t - self.scheduler.now), self._step, name=f"{self.name}/process")

    def _next(self) -> None:
        if not self._fifo:
            return
        arrived, payload = self._fifo.popleft()
        self._fifo_used -= 1 + psdu_bytes(len(payload))
        # The next frame starts when the previous one ended (exact time), or when it arrived.
        self._t = max(self._t, arrived)
        self._start(payload)
