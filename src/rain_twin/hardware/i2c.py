"""The robot's I2C bus: the TMote Sky as the only master, the three PSoCs as slaves (§4.1.2).

Firmware on the TMote calls the master side as processes (:mod:`rain_twin.sim.contiki`):
``acked = yield from bus.write(addr7, data)`` and ``data = yield from bus.read(addr7, n)``.
Each transfer yields one ``Wait`` for its time on the wire and the slave sees it as the
PSoC's I2CHW block would:

* a **write** is delivered whole, ``slave.on_write(data)``, at the end of the transfer
  (the PSoC raises WR_COMPLETE at the STOP);
* a **read** latches ``slave.on_read(n)`` when the address is acknowledged, at the start
  (the slave shifts out the buffer the master then clocks in).

Bit accounting (standard mode 100 kbit/s, fast mode 400 kbit/s): START (1 bit time)
+ address byte + data bytes, 9 bit times each (8 bits + ACK/NACK) + STOP (1 bit time):
``t = (2 + 9 * (1 + n)) / bitrate``. A 20-byte write at 100 kbit/s takes 191 bit times,
1.91 ms; at 400 kbit/s 0.4775 ms. Clock stretching and the master's own inter-byte gaps
are not modelled.

NACK: an address with no slave, or a slave put in the NACK fault (:meth:`I2CBus.set_nack`),
leaves SDA high on the address byte's ninth bit. The C ignores ``i2c_write``'s result
(A.1.1 ``i2cSend``, A.1.2), so the master still clocks every byte: the transfer takes its
full time, a write reaches nobody, and a read returns 0xFF for every byte (the pull-ups).
The bus counts NACKs; nothing raises.

Every transfer is an :class:`I2CRecord` given to each observer (:meth:`I2CBus.subscribe`),
stamped with the bus clock (the TMote's simulated time), so a logger can see the bus.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol

from rain_twin.sim.contiki import Process, Wait

STANDARD_MODE_BPS = 100_000
FAST_MODE_BPS = 400_000
START_STOP_BITS = 2          # START + STOP, one bit time each
BITS_PER_BYTE = 9            # 8 data bits + ACK/NACK
PULL_UP_BYTE = 0xFF          # what the master reads when no slave drives SDA


class I2CSlave(Protocol):
    """A PSoC's I2CHW slave face: a completed write, a read of n bytes."""

    def on_write(self, data: bytes) -> None: ...

    def on_read(self, n: int) -> bytes: ...


@dataclass(frozen=True)
class I2CRecord:
    """One transfer on the wire: times (s), 7-bit address, direction, bytes, address ACK."""

    t_start: float
    t_end: float
    addr: int
    rw: Literal["w", "r"]
    data: bytes
    acked: bool


def transfer_time(n_bytes: int, bitrate: float = STANDARD_MODE_BPS) -> float:
    """Seconds on the wire for a transfer of ``n_bytes`` data bytes (see the module's bit accounting)."""
    return (START_STOP_BITS + BITS_PER_BYTE * (1 + int(n_bytes))) / float(bitrate)


class I2CBus:
    """One I2C bus with slaves attached by 7-bit address; the master side is two processes.

    ``clock`` returns the current simulated time (the TMote's); ``bitrate`` is 100 000
    (standard mode, the default) or 400 000 (fast mode) bit/s.
    """

    def __init__(self, clock: Callable[[], float], bitrate: int = STANDARD_MODE_BPS) -> None:
        if bitrate not in (STANDARD_MODE_BPS, FAST_MODE_BPS):
            raise ValueError(f"I2C bitrate must be {STANDARD_MODE_BPS} or {FAST_MODE_BPS} bit/s, "
                             f"got {bitrate}")
        self.clock = clock
        self.bitrate = bitrate
        self._slaves: dict[int, I2CSlave] = {}
        self._nacking: set[int] = set()
        self._observers: list[Callable[[I2CRecord], None]] = []
        self._busy = False
        self.writes = 0
        self.reads = 0
        self.nacks = 0
        self.last: I2CRecord | None = None

    # --- wiring -----------------------------------------------------------------------
    def attach(self, addr7: int, slave: I2CSlave) -> None:
        """Put ``slave`` on the bus at 7-bit address ``addr7``."""
        addr7 = _check_addr(addr7)
        if addr7 in self._slaves:
            raise ValueError(f"I2C address 0x{addr7:02x} is already taken")
        self._slaves[addr7] = slave

    def detach(self, addr7: int) -> None:
        """Remove the slave at ``addr7`` (it will NACK from now on)."""
        self._slaves.pop(_check_addr(addr7), None)

    def set_nack(self, addr7: int, nack: bool = True) -> None:
        """Fault injection: the slave at ``addr7`` NACKs its address (or answers again)."""
        addr7 = _check_addr(addr7)
        if nack:
            self._nacking.add(addr7)
        else:
            self._nacking.discard(addr7)

    def slave(self, addr7: int) -> I2CSlave | None:
        return self._slaves.get(addr7)

    def subscribe(self, observer: Callable[[I2CRecord], None]) -> None:
        """Call ``observer(record)`` after every transfer."""
        self._observers.append(observer)

    def transfer_time(self, n_bytes: int) -> float:
        return transfer_time(n_bytes, self.bitrate)

    def acks(self, addr7: int) -> bool:
        """Would the address byte of ``addr7`` be acknowledged now?"""
        return addr7 in self._slaves and addr7 not in self._nacking

    # --- master side (processes) ---------------------------------------------------------
    def write(self, addr7: int, data: bytes) -> Process[bool]:
        """``i2c_start; i2c_write(addr<<1); i2c_write(b)...; i2c_stop``. Returns the address ACK."""
        addr7 = _check_addr(addr7)
        data = bytes(data)
        self._begin()
        t0 = self.clock()
        acked = self.acks(addr7)
        try:
            yield Wait(self.transfer_time(len(data)))
        finally:
            self._busy = False
        self.writes += 1
        if acked:
            self._slaves[addr7].on_write(data)
        else:
            self.nacks += 1
        self._record(I2CRecord(t0, t0 + self.transfer_time(len(data)), addr7, "w", data, acked))
        return acked

    def read(self, addr7: int, n: int) -> Process[bytes]:
        """``i2c_start; i2c_write(addr<<1|1); i2c_read(1)... i2c_read(0); i2c_stop``: n bytes."""
        addr7 = _check_addr(addr7)
        n = int(n)
        if n < 0:
            raise ValueError(f"cannot read {n} bytes")
        self._begin()
        t0 = self.clock()
        acked = self.acks(addr7)
        if acked:
            data = bytes(self._slaves[addr7].on_read(n))[:n]
            data += bytes([PULL_UP_BYTE]) * (n - len(data))
        else:
            data = bytes([PULL_UP_BYTE]) * n
        try:
            yield Wait(self.transfer_time(n))
        finally:
            self._busy = False
        self.reads += 1
        if not acked:
            self.nacks += 1
        self._record(I2CRecord(t0, t0 + self.transfer_time(n), addr7, "r", data, acked))
        return data

    # --- internals ------------------------------------------------------------------------
    def _begin(self) -> None:
        if self._busy:
            raise RuntimeError("I2C bus: a transfer started while another is on the wire "
                               "(the TMote is the only master and runs one process at a time)")
        self._busy = True

    def _record(self, record: I2CRecord) -> None:
        self.last = record
        for observer in self._observers:
            observer(record)


def _check_addr(addr7: int) -> int:
    addr7 = int(addr7)
    if not 0 <= addr7 <= 0x7F:
        raise ValueError(f"I2C address 0x{addr7:x} is not a 7-bit address")
    return addr7
