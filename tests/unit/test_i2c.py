"""The TMote's I2C bus: bit timing, delivery at the STOP, NACK handling as the C, observers."""

from __future__ import annotations

import math

import pytest

from rain_twin.sim.contiki import ProcessClock, Wait
from rain_twin.hardware.i2c import (
    FAST_MODE_BPS,
    STANDARD_MODE_BPS,
    I2CBus,
    transfer_time,
)
from rain_twin.hardware.tmote import TMote
from rain_twin.sim.scheduler import Scheduler


class Slave:
    """A PSoC stand-in: remembers writes (with the bus time they arrived), answers reads."""

    def __init__(self, clock, answer: bytes = b"\x01\x02\x03") -> None:
        self.clock = clock
        self.answer = answer
        self.writes: list[tuple[float, bytes]] = []
        self.reads: list[int] = []

    def on_write(self, data: bytes) -> None:
        self.writes.append((self.clock(), bytes(data)))

    def on_read(self, n: int) -> bytes:
        self.reads.append(n)
        return self.answer[:n]


def _bus(bitrate=STANDARD_MODE_BPS):
    clock = ProcessClock()
    bus = I2CBus(clock, bitrate)
    slave = Slave(clock)
    bus.attach(0x11, slave)
    return clock, bus, slave


@pytest.mark.parametrize("bitrate, expected_s", [(STANDARD_MODE_BPS, 1.91e-3), (FAST_MODE_BPS, 0.4775e-3)])
def test_20_byte_write_takes_191_bit_times(bitrate, expected_s):
    # START + 21 bytes x (8 bits + ACK) + STOP = 191 bit times
    assert transfer_time(20, bitrate) == pytest.approx(expected_s, rel=1e-12)
    clock, bus, slave = _bus(bitrate)
    records = []
    bus.subscribe(records.append)
    acked = clock.run(bus.write(0x11, bytes(range(20))))
    assert acked is True
    assert clock() == pytest.approx(expected_s, rel=1e-12)
    assert clock.waits == [pytest.approx(expected_s)]
    (rec,) = records
    assert (rec.addr, rec.rw, rec.data, rec.acked) == (0x11, "w", bytes(range(20)), True)
    assert rec.t_end - rec.t_start == pytest.approx(expected_s, rel=1e-12)
    # delivered at the STOP, i.e. at the end of the transfer
    assert slave.writes == [(pytest.approx(expected_s), bytes(range(20)))]


def test_write_is_delivered_only_when_the_transfer_ends():
    _, bus, slave = _bus()
    gen = bus.write(0x11, b"\x7d\x12\x50\x50\x7e")
    wait = next(gen)
    assert isinstance(wait, Wait) and wait.seconds == pytest.approx((2 + 9 * 6) / 100_000)
    assert slave.writes == []                     # still on the wire
    with pytest.raises(StopIteration) as stop:
        next(gen)
    assert stop.value.value is True
    assert slave.writes[0][1] == b"\x7d\x12\x50\x50\x7e"


def test_read_timing_and_padding_past_the_slave_buffer():
    clock, bus, slave = _bus()
    data = clock.run(bus.read(0x11, 6))
    # slave has 3 bytes; the rest is SDA left high (0xFF)
    assert data == b"\x01\x02\x03\xff\xff\xff"
    assert clock() == pytest.approx((2 + 9 * 7) / 100_000)
    assert slave.reads == [6]
    assert bus.reads == 1 and bus.nacks == 0


def test_absent_address_is_nacked_counted_and_costs_the_full_transfer():
    clock, bus, slave = _bus()
    records = []
    bus.subscribe(records.append)
    # the C ignores i2c_write's result and keeps clocking the bytes
    assert clock.run(bus.write(0x12, b"\x7d\x12\x50\x50\x7e")) is False
    assert clock() == pytest.approx(transfer_time(5))
    # a read from nobody returns the pull-ups
    assert clock.run(bus.read(0x10, 1)) == b"\xff"
    assert bus.nacks == 2
    assert [r.acked for r in records] == [False, False]
    assert slave.writes == [] and slave.reads == []


def test_nacking_slave_fault_and_recovery():
    clock, bus, slave = _bus()
    bus.set_nack(0x11)
    assert clock.run(bus.write(0x11, b"abc")) is False
    assert clock.run(bus.read(0x11, 3)) == b"\xff\xff\xff"
    assert slave.writes == [] and slave.reads == []
    assert bus.nacks == 2
    bus.set_nack(0x11, False)
    assert clock.run(bus.write(0x11, b"abc")) is True
    assert clock.run(bus.read(0x11, 3)) == b"\x01\x02\x03"
    assert bus.nacks == 2


def test_bad_configuration_is_refused():
    with pytest.raises(ValueError, match="bitrate"):
        I2CBus(ProcessClock(), 200_000)
    clock, bus, _ = _bus()
    with pytest.raises(ValueError, match="7-bit"):
        bus.attach(0x80, Slave(clock))
    with pytest.raises(ValueError, match="already taken"):
        bus.attach(0x11, Slave(clock))


def test_two_transfers_at_once_are_a_programming_error():
    _, bus, _ = _bus()
    first = bus.write(0x11, b"a")
    next(first)
    with pytest.raises(RuntimeError, match="another is on the wire"):
        next(bus.write(0x11, b"b"))


def _scheduler() -> Scheduler:
    return Scheduler(0.001, lambda n: None)      # no physics: time alone


@pytest.mark.parametrize("bitrate", [STANDARD_MODE_BPS, FAST_MODE_BPS])
def test_on_the_scheduler_the_tmote_clock_is_exact_and_steps_round_up(bitrate):
    """The TMote runner keeps exact bus time; the slave sees the write at the next 1 ms step."""
    sched = _scheduler()
    tmote = TMote(sched)
    bus = I2CBus(tmote.time, bitrate)
    arrivals = []
    slave = Slave(lambda: sched.now)
    bus.attach(0x11, slave)
    records = []
    bus.subscribe(records.append)

    def process(_payload):
        for _ in range(3):
            yield from bus.write(0x11, bytes(20))
        arrivals.append(tmote.time())

    tmote.handler = process
    sched.at(0.010, lambda: tmote.receive(b"go"), name="go")
    sched.run_until(0.1)
    t20 = transfer_time(20, bitrate)
    # exact: three back-to-back transfers, no per-transfer rounding
    assert [r.t_start for r in records] == pytest.approx([0.010, 0.010 + t20, 0.010 + 2 * t20])
    assert arrivals == [pytest.approx(0.010 + 3 * t20)]
    # the slave ran at the first physics step at or after each STOP
    steps = [round(t / sched.timestep) for t, _ in slave.writes]
    assert steps == [math.ceil((0.010 + k * t20) / 0.001 - 1e-9) for k in (1, 2, 3)]
