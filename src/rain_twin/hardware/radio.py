"""The 802.15.4 radio channel between the visual server and the robots' TMote Sky (§2, §4.1.1).

A broadcast medium at 250 kbit/s. A sender (the visual server's mote, or any named
source) calls :meth:`RadioMedium.broadcast`; its frames leave one at a time through
unslotted CSMA-CA as IEEE 802.15.4-2003 specifies it:

    NB = 0, BE = macMinBE (3)
    repeat: wait random(0 .. 2^BE - 1) unit backoff periods (320 us each),
            CCA (8 symbols, 128 us); idle -> transmit after the RX/TX turnaround
            (12 symbols, 192 us); busy -> NB += 1, BE = min(BE + 1, macMaxBE = 5),
            and after macMaxCSMABackoffs (4) busy CCAs the frame is dropped.

Airtime counts the whole PPDU: payload + :data:`FRAME_OVERHEAD_BYTES` (PHY preamble 4,
SFD 1, length 1; MAC frame control 2, sequence 1, destination PAN 2, destination and
source short address 2 + 2, FCS 2; IPv4 20 and UDP 8, as uIP sends them) -- 57 bytes,
1.824 ms for the 12-byte localisation datagram.

The channel is reserved from a successful CCA to the end of the frame, so frames never
overlap on air: CCA is perfect and there are no collisions (a simplification; with one
sender, the visual server, the thesis setup has none). Each receiver (a robot's TMote)
has its own packet-loss probability and latency (fixed + uniform jitter), drawn from
its own generator; every generator is spawned from the one seed of the run, the medium
taking the first child and each receiver the next, in attach order. Deliveries are
scheduler events.

A source may reach the air through a serial link first (:meth:`RadioMedium.serial_link`): the
visual server's PC hands its datagrams to a gateway mote over SLIP (Contiki 2.0's
``platform/sky/gateway.c``: SLIP over USB at ``BAUD2UBR(115200)`` on one side, the CC2420 at
172.16.0.1/16 on the other; the robots' motes are configured as ``platform/sky/client.c``,
172.16.0.x with that default router). A frame then enters the gateway's CSMA-CA only once its
IP packet has crossed the line (:func:`slip_time`), one packet after the other.

Backoffs and CCAs run on exact (sub-millisecond) times in the medium's own event list,
processed lazily up to the scheduler's time; only deliveries and wake-ups are rounded
to physics steps. The receivers of one frame whose deliveries fall on the same physics
step get them in one scheduler event, in attach order, as their separate events would
have run them: those were pushed one after the other, so nothing ran between them.
Optionally every transmitted datagram is also sent as a real UDP
packet (``udp_mirror=(host, port)``) so an outside program can listen to the air.
"""

from __future__ import annotations

import heapq
import itertools
import socket
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from rain_twin.core.protocol import UDP_PORT

if TYPE_CHECKING:
    from rain_twin.sim.scheduler import Scheduler

BITRATE_BPS = 250_000
SYMBOL_S = 16e-6                     # O-QPSK 2.4 GHz: 62.5 ksymbol/s
UNIT_BACKOFF_S = 20 * SYMBOL_S       # aUnitBackoffPeriod, 320 us
CCA_S = 8 * SYMBOL_S                 # CCA detection time, 128 us
TURNAROUND_S = 12 * SYMBOL_S         # aTurnaroundTime RX -> TX, 192 us
MAC_MIN_BE = 3
MAC_MAX_BE = 5
MAC_MAX_CSMA_BACKOFFS = 4

PHY_OVERHEAD_BYTES = 4 + 1 + 1       # preamble, SFD, PHR (frame length)
MAC_OVERHEAD_BYTES = 2 + 1 + 2 + 2 + 2 + 2   # FCF, seq, dst PAN, dst addr, src addr, FCS
IP_UDP_OVERHEAD_BYTES = 20 + 8       # uIP IPv4 + UDP headers
FRAME_OVERHEAD_BYTES = PHY_OVERHEAD_BYTES + MAC_OVERHEAD_BYTES + IP_UDP_OVERHEAD_BYTES  # 45
MAX_PSDU_BYTES = 127                 # aMaxPHYPacketSize
MAX_PAYLOAD_BYTES = MAX_PSDU_BYTES - MAC_OVERHEAD_BYTES - IP_UDP_OVERHEAD_BYTES        # 88

SLIP_BAUD = 115_200                  # gateway.c: slip_arch_init(BAUD2UBR(115200)), 8N1
SLIP_END, SLIP_ESC = 0xC0, 0xDB      # RFC 1055: END delimits a packet; END and ESC in it take two bytes

DEFAULT_LATENCY_S = 0.5e-3           # chosen: CC2420 FIFOP -> SPI read of ~50 bytes -> uIP
DEFAULT_JITTER_S = 0.5e-3            # chosen: uniform 0..0.5 ms on top (interrupt latency)
DEFAULT_SOURCE = "visual_server"
_TIME_EPS_S = 1e-9                   # events this close to the scheduler time are due


def _in_turn(calls: list[Callable[[], None]]) -> Callable[[], None]:
    """One scheduler event that makes ``calls`` one after the other."""
    def run() -> None:
        for call in calls:
            call()
    return run


def airtime(payload_len: int) -> float:
    """Seconds on air for a UDP payload of ``payload_len`` bytes (whole PPDU)."""
    return (int(payload_len) + FRAME_OVERHEAD_BYTES) * 8 / BITRATE_BPS


def slip_bytes(payload: bytes) -> int:
    """Bytes on the SLIP line for a UDP ``payload``: END, the IPv4 + UDP headers and the payload
    (its END and ESC bytes escaped; the headers' own are not modelled), END."""
    return 2 + IP_UDP_OVERHEAD_BYTES + len(payload) + sum(1 for b in payload if b in (SLIP_END, SLIP_ESC))


def slip_time(payload: bytes, baud: float = SLIP_BAUD) -> float:
    """Seconds a UDP ``payload``'s packet takes on the SLIP line (10 bit times a byte): 3.65 ms
    for a 12-byte datagram without escapes at 115200 baud."""
    return slip_bytes(payload) * 10 / float(baud)


def psdu_bytes(payload_len: int) -> int:
    """Bytes of the MAC frame (what the CC2420 stores in its RXFIFO, after its length byte)."""
    return int(payload_len) + MAC_OVERHEAD_BYTES + IP_UDP_OVERHEAD_BYTES


@dataclass(frozen=True)
class FrameRecord:
    """One frame that went on air (or failed channel access: ``t_start`` is None)."""

    seq: int
    source: str
    port: int
    payload: bytes
    t_queued: float
    t_start: float | None
    t_end: float | None
    backoffs: int


@dataclass
class ReceiverStats:
    """Per receiver: frames on air while attached, delivered, lost, and for another port."""

    sent: int = 0
    delivered: int = 0
    lost: int = 0
    other_port: int = 0


@dataclass
class Receiver:
    """A TMote's radio on the medium. ``on_receive(payload)`` is called at delivery
    (``on_receive(payload, seq)`` when attached with ``frame_seq=True``); ``on_lost(payload, seq)``,
    if given, for a frame the radio lost on the way to it."""

    name: str
    on_receive: Callable[..., None]
    loss: float
    latency_s: float
    jitter_s: float
    port: int
    rng: np.random.Generator
    stats: ReceiverStats = field(default_factory=ReceiverStats)
    frame_seq: bool = False
    on_lost: Callable[[bytes, int], None] | None = None


@dataclass
class _Frame:
    seq: int
    source: str
    port: int
    payload: bytes
    t_queued: float
    nb: int = 0
    be: int = MAC_MIN_BE
    backoffs: int = 0


@dataclass
class _Source:
    name: str
    queue: deque = field(default_factory=deque)
    active: _Frame | None = None
    sent: int = 0
    failures: int = 0
    serial_baud: float | None = None     # a serial link before the air (the gateway's SLIP)
    serial_free_at: float = float("-inf")


LOG_FRAMES = 4096


class RadioMedium:
    """The shared channel: CSMA-CA senders, seeded lossy receivers, an optional UDP mirror."""

    def __init__(self, scheduler: Scheduler,
                 seed: int | np.random.SeedSequence | np.random.Generator = 0,
                 *, udp_mirror: tuple[str, int] | None = None) -> None:
        self.scheduler = scheduler
        if isinstance(seed, np.random.Generator):
            self._spawn: Callable[[], np.random.Generator] = lambda: seed.spawn(1)[0]
        else:
            ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
            self._spawn = lambda: np.random.default_rng(ss.spawn(1)[0])
        self.rng = self._spawn()                    # the CSMA backoffs
        self.receivers: dict[str, Receiver] = {}
        self._sources: dict[str, _Source] = {}
        self._events: list[tuple[float, int, Callable[[], None]]] = []
        self._eseq = itertools.count()
        self._fseq = itertools.count()
        self._wake_at: float | None = None
        self._reserved: list[tuple[float, float]] = []   # channel reservations (CCA end, frame end)
        # the last frames on the air, for tests and quick looks (the MCAP log holds what a run
        # needs): bounded, so an hour's run does not keep every frame
        self.log: deque[FrameRecord] = deque(maxlen=LOG_FRAMES)
        self._observers: list[Callable[[FrameRecord], None]] = []
        self.udp_mirror = udp_mirror
        self.mirror_errors = 0
        self._sock: socket.socket | None = None
        if udp_mirror is not None:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    # --- wiring --------------------------------------------------------------------------
    def attach(self, name: str, on_receive: Callable[..., None], *, loss: float = 0.0,
               latency_s: float = DEFAULT_LATENCY_S, jitter_s: float = DEFAULT_JITTER_S,
               port: int = UDP_PORT, rng: np.random.Generator | None = None, frame_seq: bool = False,
               on_lost: Callable[[bytes, int], None] | None = None) -> Receiver:
        """Register a receiver; its generator is the next child of the run's seed unless given.
        ``frame_seq``: call ``on_receive(payload, seq)`` with the frame's number."""
        if name in self.receivers:
            raise ValueError(f"radio receiver {name!r} is already attached")
        if not 0.0 <= loss <= 1.0:
            raise ValueError(f"radio receiver {name!r}: loss must be in [0, 1], got {loss}")
        if latency_s < 0 or jitter_s < 0:
            raise ValueError(f"radio receiver {name!r}: latency and jitter must be >= 0")
        rx = Receiver(name, on_receive, float(loss), float(latency_s), float(jitter_s), int(port),
                      rng if rng is not None else self._spawn(), frame_seq=frame_seq, on_lost=on_lost)
        self.receivers[name] = rx
        return rx

    def detach(self, name: str) -> None:
        self.receivers.pop(name, None)

    def subscribe(self, observer: Callable[[FrameRecord], None]) -> None:
        """Call ``observer(record)`` for every frame once its time on air is decided."""
        self._observers.append(observer)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    # --- sending -------------------------------------------------------------------------
    def serial_link(self, source: str = DEFAULT_SOURCE, baud: float = SLIP_BAUD) -> None:
        """From now on, ``source``'s frames cross a SLIP line at ``baud`` before its CSMA-CA."""
        if not baud > 0:
            raise ValueError(f"radio: serial link of {source!r} at {baud} baud")
        self._sources.setdefault(source, _Source(source)).serial_baud = float(baud)

    def broadcast(self, payload: bytes, port: int = UDP_PORT, source: str = DEFAULT_SOURCE) -> None:
        """Queue a UDP broadcast from ``source``; it goes on air after CSMA-CA."""
        payload = bytes(payload)
        if len(payload) > MAX_PAYLOAD_BYTES:
            raise ValueError(f"radio: a {len(payload)}-byte payload does not fit one 802.15.4 "
                             f"frame (at most {MAX_PAYLOAD_BYTES})")
        now = self.scheduler.now
        self._advance(now)
        src = self._sources.setdefault(source, _Source(source))
        frame = _Frame(next(self._fseq), source, int(port), payload, now)
        if src.serial_baud is not None:
            t_in = max(now, src.serial_free_at) + slip_time(payload, src.serial_baud)
            src.serial_free_at = t_in
            self._push(t_in, lambda: self._enqueue(src, frame, t_in))
        else:
            self._enqueue(src, frame, now)
        self._arm()

    def _enqueue(self, src: _Source, frame: _Frame, t: float) -> None:
        src.queue.append(frame)
        if src.active is None:
            self._next_frame(src, t)

    def sources(self) -> dict[str, tuple[int, int, int]]:
        """Per source: (frames sent, channel-access failures, frames still queued)."""
        return {n: (s.sent, s.failures, len(s.queue) + (s.active is not None))
                for n, s in self._sources.items()}

    @property
    def idle(self) -> bool:
        """No frame queued, in backoff or on air."""
        return not self._events and all(s.active is None and not s.queue for s in self._sources.values())

    # --- CSMA-CA on exact times --------------------------------------------------------------
    def _next_frame(self, src: _Source, t: float) -> None:
        if not src.queue:
            src.active = None
            return
        frame = src.queue.popleft()
        src.active = frame
        self._backoff(frame, t)

    def _backoff(self, frame: _Frame, t: float) -> None:
        slots = int(self.rng.integers(0, 2 ** frame.be))
        frame.backoffs += 1
        t_cca = t + slots * UNIT_BACKOFF_S
        self._push(t_cca, lambda: self._cca(frame, t_cca))

    def _busy(self, t0: float, t1: float) -> bool:
        return any(a < t1 and t0 < b for a, b in self._reserved)

    def _cca(self, frame: _Frame, t: float) -> None:
        self._reserved = [(a, b) for a, b in self._reserved if b > t]
        src = self._sources[frame.source]
        if self._busy(t, t + CCA_S):
            frame.nb += 1
            frame.be = min(frame.be + 1, MAC_MAX_BE)
            if frame.nb > MAC_MAX_CSMA_BACKOFFS:
                src.failures += 1
                self._publish(FrameRecord(frame.seq, frame.source, frame.port, frame.payload,
                                          frame.t_queued, None, None, frame.backoffs))
                self._next_frame(src, t + CCA_S)
            else:
                self._backoff(frame, t + CCA_S)
            return
        t_start = t + CCA_S + TURNAROUND_S
        t_end = t_start + airtime(len(frame.payload))
        self._reserved.append((t + CCA_S, t_end))
        src.sent += 1
        record = FrameRecord(frame.seq, frame.source, frame.port, frame.payload, frame.t_queued,
                             t_start, t_end, frame.backoffs)
        self._publish(record)
        self._mirror(frame.payload)
        batches: dict[int, list[Callable[[], None]]] = {}
        for rx in list(self.receivers.values()):
            self._schedule_delivery(rx, frame, t_end, batches)
        for step, calls in batches.items():
            self.scheduler.at_step(step, calls[0] if len(calls) == 1 else _in_turn(calls), name="radio-deliver")
        self._push(t_end, lambda: self._next_frame(src, t_end))

    def _schedule_delivery(self, rx: Receiver, frame: _Frame, t_end: float,
                           batches: dict[int, list[Callable[[], None]]]) -> None:
        # Two draws per frame per receiver, always, so a receiver's stream does not depend
        # on what happened to earlier frames.
        u_loss = float(rx.rng.random())
        u_jit = float(rx.rng.random())
        rx.stats.sent += 1
        t_deliver = t_end + rx.latency_s + u_jit * rx.jitter_s
        payload = frame.payload
        seq = frame.seq
        step = self.scheduler.step_after(max(0.0, t_deliver - self.scheduler.now))
        if u_loss < rx.loss:
            rx.stats.lost += 1
            if rx.on_lost is not None and frame.port == rx.port:
                on_lost = rx.on_lost
                batches.setdefault(step, []).append(lambda: on_lost(payload, seq))
            return
        if frame.port != rx.port:
            rx.stats.other_port += 1
            return

        def deliver() -> None:
            rx.stats.delivered += 1
            if rx.frame_seq:
                rx.on_receive(payload, seq)
            else:
                rx.on_receive(payload)

        batches.setdefault(step, []).append(deliver)

    def _publish(self, record: FrameRecord) -> None:
        self.log.append(record)
        for observer in self._observers:
            observer(record)

    def _mirror(self, payload: bytes) -> None:
        if self._sock is None or self.udp_mirror is None:
            return
        try:
            self._sock.sendto(payload, self.udp_mirror)
        except OSError:
            self.mirror_errors += 1

    # --- the medium's own event list -----------------------------------------------------------
    def _push(self, t: float, fn: Callable[[], None]) -> None:
        heapq.heappush(self._events, (t, next(self._eseq), fn))

    def _advance(self, t: float) -> None:
        while self._events and self._events[0][0] <= t + _TIME_EPS_S:
            _, _, fn = heapq.heappop(self._events)
            fn()

    def _arm(self) -> None:
        if not self._events:
            return
        t_next = self._events[0][0]
        if self._wake_at is not None and self._wake_at <= t_next:
            return
        self._wake_at = t_next
        self.scheduler.after(max(0.0, t_next - self.scheduler.now), self._wake, name="radio-csma")

    def _wake(self) -> None:
        self._wake_at = None
        self._advance(self.scheduler.now)
        self._arm()
