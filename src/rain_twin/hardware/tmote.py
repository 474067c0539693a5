"""The TMote Sky's CPU and the CC2420's RX FIFO, for the TMote's main process.

The main process (tmote/main_process.py, A.1.3) is a Contiki process: a generator that
yields :class:`~rain_twin.sim.contiki.Wait` for the time its I2C transfers, busy waits and
UART prints take. :class:`TMote` runs it on the scheduler: each ``Wait`` resumes it after that
much simulated time. The TMote keeps its own exact clock (I2C bit times and busy waits are not
whole physics steps), and resumes at the first step at or after it, so the rounding never
accumulates. While it is busy with one datagram, arriving frames wait in the CC2420's 128-byte
RX FIFO (the process is not preempted, and the radio driver runs only when it yields). What
happens when a frame does not fit is the driver's, :data:`RX_DRIVERS`:

* ``"contiki_2007"`` -- Contiki 2.0/2.1's ``core/dev/cc2420.c`` (and ``simple-cc2420.c``), the radio
  stack of 2007. The FIFOP interrupt reads the length byte and the 9-byte MAC header of the
  first frame that arrives while the process is busy (``__cc2420_intr``: 10 bytes out of the
  FIFO) and leaves the rest for ``cc2420_process``; later frames wait whole (1 + 51 bytes for a
  12-byte datagram). A frame that does not fit overflows the FIFO (the CC2420 then receives
  nothing until it is flushed). When the process yields, ``cc2420_process`` reads the payload of
  the frame in the works and, seeing the overflow (``FIFOP && !FIFO``), strobes ``SFLUSHRX``:
  every other frame in the FIFO is lost too. Then it hands the frame it read to uIP.
* ``"keep_queued"`` -- only the frame that does not fit is lost; the queued ones survive (the
  twin's model before the 2007 driver was read; kept as a named option).
* ``"isr_table"`` (a deviation, for the twin profile) -- the FIFOP interrupt reads every frame
  whole while the process is busy (about 0.4 ms of SPI for a 52-byte frame, run inside the busy
  waits) into a table in RAM that keeps each robot's newest datagram (8 robots x 12 bytes of the
  MSP430's 10 KB); the process takes them in the order they came. Nothing waits in the 128-byte
  FIFO, so nothing overflows it; a datagram replaced by a newer one of the same robot before
  the process took it is ``"superseded"``.

Each frame the TMote loses is counted and told to ``on_drop(payload, reason, seq)`` with reason
``"overflow"`` (it did not fit, or came while the FIFO was overflowed), ``"flush"`` (SFLUSHRX
cleared it) or ``"superseded"``; ``seq`` is the radio's frame number (-1 when the frame came from
elsewhere).

:meth:`TMote.post` hands the main process a Contiki event that is not a frame (an etimer's
expiry): it runs at once if the CPU is idle, otherwise as soon as the running process ends,
before the next queued frame (Contiki's event queue is served before the radio driver's poll).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Generator
from dataclasses import dataclass

from rain_twin.hardware.radio import psdu_bytes
from rain_twin.sim.contiki import Wait
from rain_twin.sim.scheduler import Scheduler

CC2420_RXFIFO_BYTES = 128     # CC2420 datasheet: 128-byte RX FIFO (length byte + MPDU per frame)
# __cc2420_intr (Contiki 2.0 core/dev/cc2420.c) reads the length byte, then fc0, fc1, seq, dst_pan
# (5 bytes) and dst, src (4 bytes) of the frame it starts; its payload and footer stay in the FIFO
CC2420_ISR_READ_BYTES = 1 + 5 + 4
RX_DRIVERS = ("contiki_2007", "keep_queued", "isr_table")


@dataclass
class TMoteCounters:
    frames: int = 0          # frames the radio delivered to this TMote
    queued: int = 0          # of those, waited in the RX FIFO because the process was busy
    overflow: int = 0        # lost on arrival: the RX FIFO was full (or overflowed, awaiting its flush)
    flushed: int = 0         # lost from the RX FIFO by the driver's SFLUSHRX after an overflow
    superseded: int = 0      # "isr_table": replaced by a newer datagram of the same robot before handled
    handled: int = 0         # handed to the process

    @property
    def lost(self) -> int:
        """Frames that came and never reached the process, every way."""
        return self.overflow + self.flushed + self.superseded


class TMote:
    """The TMote Sky's CPU for the main process: runs ``handler(payload)`` processes one at a time."""

    def __init__(self, scheduler: Scheduler, handler: Callable[[bytes], Generator[Wait, None, None]] | None = None,
                 *, name: str = "tmote", rx_fifo_bytes: int = CC2420_RXFIFO_BYTES,
                 rx_driver: str = "keep_queued") -> None:
        if rx_driver not in RX_DRIVERS:
            raise ValueError(f"rx_driver {rx_driver!r}: expected one of {', '.join(RX_DRIVERS)}")
        self.scheduler = scheduler
        self.handler = handler
        self.name = name
        self.rx_fifo_bytes = rx_fifo_bytes
        self.rx_driver = rx_driver
        self._fifo: deque[tuple[float, bytes, int]] = deque()
        self._fifo_used = 0
        self._overflowed = False            # "contiki_2007": the FIFO overflowed; nothing is received until SFLUSHRX
        self._gen: Generator[Wait, None, None] | None = None
        self._event: Callable[[], Generator[Wait, None, None]] | None = None   # one pending etimer event
        self._t = 0.0                       # exact process time while busy
        self.counters = TMoteCounters()
        self.busy_time = 0.0                # total simulated seconds spent in the process
        # a frame that never reached the process: (payload, reason, the radio's frame seq)
        self.on_drop: list[Callable[[bytes, str, int], None]] = []

    @property
    def busy(self) -> bool:
        return self._gen is not None

    def time(self) -> float:
        """The TMote's exact clock: the process's time while it runs, else the scheduler's."""
        return self._t if self._gen is not None else self.scheduler.now

    def receive(self, payload: bytes, seq: int = -1) -> None:
        """Radio callback: a frame for this mote (``seq``: the radio's frame number)."""
        self.counters.frames += 1
        if self._gen is None:
            self._t = self.scheduler.now
            self._start(payload)
            return
        if self.rx_driver == "isr_table":
            robot = payload[0] if payload else -1
            for i, (_, old, old_seq) in enumerate(self._fifo):
                if (old[0] if old else -1) == robot:
                    del self._fifo[i]
                    self.counters.superseded += 1
                    self._drop(old, "superseded", old_seq)
                    break
            self.counters.queued += 1
            self._fifo.append((self.scheduler.now, payload, seq))
            return
        need = 1 + psdu_bytes(len(payload))
        if self._overflowed or self._fifo_used + need > self.rx_fifo_bytes:
            self._overflowed = self.rx_driver == "contiki_2007"
            self.counters.overflow += 1
            self._drop(payload, "overflow", seq)
            return
        self.counters.queued += 1
        if not self._fifo and self.rx_driver == "contiki_2007":
            need -= CC2420_ISR_READ_BYTES           # the FIFOP interrupt takes this frame's header now
        self._fifo.append((self.scheduler.now, payload, seq))
        self._fifo_used += need

    def post(self, event: Callable[[], Generator[Wait, None, None]]) -> None:
        """A Contiki event for the main process (``event()`` makes its process). One is kept
        pending at a time, as an etimer posts one ``PROCESS_EVENT_TIMER``."""
        if self._gen is None:
            self._t = self.scheduler.now
            self._gen = event()
            self._step()
        else:
            self._event = event

    def _drop(self, payload: bytes, reason: str, seq: int) -> None:
        for hook in self.on_drop:
            hook(payload, reason, seq)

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
        if self._event is not None:
            event, self._event = self._event, None
            self._gen = event()
            self._step()
            return
        if not self._fifo:
            return
        arrived, payload, _seq = self._fifo.popleft()
        if self.rx_driver == "contiki_2007":
            # cc2420_process: the frame in the works is read, then SFLUSHRX if the FIFO overflowed;
            # the next frame's header is read now (the fake interrupt), so it leaves 10 bytes
            if self._overflowed:
                while self._fifo:
                    _, lost, lost_seq = self._fifo.popleft()
                    self.counters.flushed += 1
                    self._drop(lost, "flush", lost_seq)
                self._overflowed = False
            self._fifo_used = sum(1 + psdu_bytes(len(p)) for _, p, _ in self._fifo)
            if self._fifo:
                self._fifo_used -= CC2420_ISR_READ_BYTES
        elif self.rx_driver == "keep_queued":
            self._fifo_used -= 1 + psdu_bytes(len(payload))
        # The next frame starts when the previous one ended (exact time), or when it arrived.
        self._t = max(self._t, arrived)
        self._start(payload)
