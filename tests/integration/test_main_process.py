"""pisa.c's pudp_process (A.1.3) with the real stubs and PSoC programs on the bus, no physics."""

from __future__ import annotations

import pytest

from rain_twin.tmote.crtk import Runtime
from rain_twin.tmote.coac import BUSY_WAIT_S, CoacMemory, CoacStub
from rain_twin.sim.contiki import ProcessClock
from rain_twin.tmote.main_process import COUNT_MES_PERIOD, PudpProcess
from rain_twin.tmote.motor_stub import MotorStub
from rain_twin.psoc.psoc_apf import PsocApf
from rain_twin.psoc.psoc_grp import PsocGrp
from rain_twin.hardware.i2c import I2CBus, transfer_time
from rain_twin.hardware.radio import psdu_bytes
from rain_twin.core.protocol import I2CAddress, Localization, MsgType, State
from rain_twin.hardware.tmote import CC2420_RXFIFO_BYTES, TMote
from rain_twin.sim.scheduler import Scheduler

from fakes import FakeAdc, MotorRecorder


def status(rid: int, u: int, v: int, th: int = 0, mt: MsgType = MsgType.STATUS) -> bytes:
    """A datagram as the visual server builds it, disc centre from the firmware formula."""
    import math

    from rain_twin.core import units
    cu, cv = units.reserved_disc_centre(u, v, math.radians(th), units.R_C_CM * units.PX_PER_CM)
    return Localization(rid, mt, u, v, th, round(cu), round(cv)).encode()


class Firmware:
    """One robot's TMote firmware and PSoC programs on a bus driven by ``clock``."""

    def __init__(self, robot_id: int = 1, clock=None, **process_kw) -> None:
        self.clock = clock or ProcessClock()
        self.bus = I2CBus(self.clock)
        self.apf = PsocApf(FakeAdc(lambda ch, n: -1024))   # nothing in range
        self.grp = PsocGrp()
        self.motor = MotorRecorder()
        self.bus.attach(I2CAddress.APF, self.apf)
        self.bus.attach(I2CAddress.GRP, self.grp)
        self.bus.attach(I2CAddress.MOTOR, self.motor)
        self.records = []
        self.bus.subscribe(self.records.append)
        self.runtime = Runtime()
        mem = CoacMemory()
        self.coac = self.runtime.register(CoacStub(self.bus, mem), "cac")
        self.runtime.register(MotorStub(self.bus), "motor")
        self.process = PudpProcess(self.runtime, robot_id, clock=self.clock, **process_kw)

    def feed(self, data: bytes) -> None:
        self.clock.run(self.process.on_datagram(data))


def test_process_begin_connects_cac_and_motor_and_inits_with_its_own_id():
    fw = Firmware(robot_id=3)
    assert fw.process.rec.bound_to == "cac" and fw.process.rec1.bound_to == "motor"
    assert [e.kind for e in fw.runtime.events] == ["bind", "bind"]
    # pisa.c hard-codes CAC_initParam(0x01, 8); the twin passes the robot's id
    assert fw.process.rec.COAC_robotIdentification() == 3


def test_final_status_for_this_robot_sets_the_goal_and_reaches_grp():
    fw = Firmware(1)
    goal = status(1, 500, 100, 0, MsgType.FINAL_STATUS)
    fw.feed(goal)
    assert fw.process.counters.goals == 1
    assert [(r.addr, r.data) for r in fw.records] == [(I2CAddress.GRP, b"\x7d" + goal[1:] + b"\x7e")]
    assert fw.grp.final_center == (goal[8] * 256 + goal[9], goal[10] * 256 + goal[11])
    # a goal for robot 2 is not ours
    fw.feed(status(2, 100, 100, 0, MsgType.FINAL_STATUS))
    assert fw.process.counters.foreign_goals == 1 and len(fw.records) == 1


def test_cycles_start_once_this_robot_is_recognised_and_run_on_every_status():
    fw = Firmware(1)
    fw.feed(status(1, 500, 100, 0, MsgType.FINAL_STATUS))
    fw.feed(status(2, 600, 400))                 # another robot (far), we are not recognised yet
    assert fw.process.counters.cycles == 0 and fw.motor.writes == []
    t0 = fw.clock()
    fw.feed(status(1, 100, 300, 0))              # ourselves: COAC_start + commandToMotor
    cycle = fw.clock() - t0
    assert fw.process.counters.cycles == 1
    expected = (transfer_time(10) + transfer_time(14) + transfer_time(6) + transfer_time(1)
                + 2 * BUSY_WAIT_S + transfer_time(5))
    assert cycle == pytest.approx(expected)       # 77.03 ms: the COAC cycle's timing budget
    assert fw.motor.writes[-1][:2] == b"\x7d\x12"
    fw.feed(status(2, 620, 400))                 # as the C: every status runs a cycle now
    assert fw.process.counters.cycles == 2
    assert fw.process.last_command in (State.STRAIGHT, State.HOLD, State.ROLL2)


class _ReturnsAState(CoacStub):
    """A COAC_start that is not a process: the load-time check (rain_twin.plugins) catches it in a
    class; here it reaches the main process, as a callable that is no function would."""

    def COAC_start(self):
        return State.HOLD


class _YieldsAFloat(CoacStub):
    def COAC_start(self):
        yield 0.001
        return int(State.HOLD)


@pytest.mark.parametrize("cls, expect", [(_ReturnsAState, "COAC_start returned <State.HOLD: "),
                                         (_YieldsAFloat, "COAC_start yielded 0.001, not a rain_twin.sim.contiki.Wait")])
def test_a_coac_process_that_is_no_process_is_the_coacs_user_error(cls, expect):
    from rain_twin.core.errors import UserError

    fw = Firmware(1)
    fw.runtime.register(cls(fw.bus, CoacMemory()), "mine")
    fw.runtime.connect("mine", fw.process.rec)
    fw.process.rec.COAC_initParam(1, 8)          # PROCESS_BEGIN did it for the first COAC
    fw.feed(status(1, 500, 100, 0, MsgType.FINAL_STATUS))
    with pytest.raises(UserError) as err:
        fw.feed(status(1, 100, 300, 0))
    assert f"COAC class {cls.__qualname__} ({__file__})" in str(err.value) and expect in str(err.value)
    assert fw.process.counters.cycles == 0 and fw.motor.writes == []


def test_own_status_cycles_only_on_this_robots_status_and_stores_the_others():
    """The listed deviation: another robot's status updates the table and costs no time."""
    fw = Firmware(1, cycle_on="own_status")
    fw.feed(status(1, 500, 100, 0, MsgType.FINAL_STATUS))
    fw.feed(status(1, 100, 300, 0))
    assert fw.process.counters.cycles == 1
    t0, n_records = fw.clock(), len(fw.records)
    fw.feed(status(2, 620, 400))
    assert fw.clock() == t0 and len(fw.records) == n_records     # no I2C, no busy wait
    assert fw.process.counters.cycles == 1 and fw.process.counters.statuses == 2
    other = Localization.decode(status(2, 620, 400))
    assert fw.coac.mem.centre(2) == (other.cx, other.cy)
    assert fw.process.rec.COAC_robotRecognized() == 0b11
    fw.feed(status(1, 110, 300, 0))
    assert fw.process.counters.cycles == 2
    with pytest.raises(ValueError, match="cycle_on"):
        Firmware(1, cycle_on="sometimes")


@pytest.mark.parametrize("bad", [
    status(1, 100, 100)[:11],                    # short
    status(1, 100, 100) + b"\x00",               # long
    b"\x01\x07" + status(1, 100, 100)[2:],        # unknown MT
    b"\x00" + status(1, 100, 100)[1:],            # id 0
    b"\x09" + status(1, 100, 100)[1:],            # id 9 (masks stop at 8)
    b"",
])
def test_malformed_datagrams_are_counted_and_dropped(bad):
    fw = Firmware(1)
    fw.feed(status(1, 500, 100, 0, MsgType.FINAL_STATUS))
    fw.feed(status(1, 100, 300))
    n_records, cycles = len(fw.records), fw.process.counters.cycles
    fw.feed(bad)
    assert fw.process.counters.malformed == 1
    assert len(fw.records) == n_records and fw.process.counters.cycles == cycles
    assert fw.process.countMes == 3               # the C counts every datagram


def test_recognised_mask_is_cleared_every_500_messages():
    fw = Firmware(1)
    # no goal: the robot would drive; keep the PSoCs but skip the cycles' cost by
    # recognising robot 2 first and ourselves only once
    fw.feed(status(2, 100, 400))                  # message 1
    assert fw.process.rec.COAC_robotRecognized() == 0b10
    fw.feed(status(1, 300, 300))                  # message 2: we are recognised
    for _ in range(COUNT_MES_PERIOD - 3):         # messages 3..499
        fw.feed(status(2, 100, 400))
    assert fw.process.countMes == COUNT_MES_PERIOD - 1
    assert fw.process.rec.COAC_robotRecognized() == 0b11
    cycles = fw.process.counters.cycles
    fw.feed(status(2, 100, 400))                  # message 500: countMes wraps, mask cleared first
    assert fw.process.counters.mask_resets == 1
    assert fw.process.rec.COAC_robotRecognized() == 0b10   # only the sender of message 500
    assert fw.process.counters.cycles == cycles            # we are no longer recognised
    fw.feed(status(1, 300, 300))
    assert fw.process.counters.cycles == cycles + 1


def _scheduler() -> Scheduler:
    return Scheduler(0.001, lambda n: None)      # no physics: time alone


def test_tmote_queues_two_frames_in_the_rx_fifo_while_busy_and_drops_the_third():
    sched = _scheduler()
    tmote = TMote(sched)
    fw = Firmware(1, clock=tmote.time)
    tmote.handler = fw.process.on_datagram
    handled_at = []
    fw.process.on_cycle.append(lambda cmd, u: handled_at.append(tmote.time()))
    dg = status(1, 100, 300)
    assert CC2420_RXFIFO_BYTES // (1 + psdu_bytes(len(dg))) == 2
    sched.at(0.000, lambda: tmote.receive(status(1, 500, 100, 0, MsgType.FINAL_STATUS)), name="goal")
    for k in range(4):                            # four statuses 5 ms apart: one cycle lasts 77 ms
        sched.at(0.010 + 0.005 * k, lambda: tmote.receive(dg), name="rx")
    sched.run_until(0.5)
    c = tmote.counters
    assert (c.frames, c.queued, c.overflow, c.handled) == (5, 2, 1, 4)
    assert fw.process.counters.cycles == 3
    cycle = handled_at[1] - handled_at[0]
    # queued frames start exactly when the previous cycle ends
    assert handled_at[2] - handled_at[1] == pytest.approx(cycle)
    assert cycle == pytest.approx(0.07703, abs=1e-5)


@pytest.mark.parametrize("mode, counts, lost, cycles", [
    # counts: (frames, queued, overflow, flushed, handled)
    ("contiki_2007", (6, 2, 2, 1, 3), [("overflow", 3), ("overflow", 4), ("flush", 2)], 2),
    ("keep_queued", (6, 2, 2, 0, 4), [("overflow", 3), ("overflow", 4)], 3),
], ids=["contiki_2007", "keep_queued"])
def test_contiki_2_0s_driver_flushes_the_queued_frame_after_an_overflow(mode, counts, lost, cycles):
    """core/dev/cc2420.c of Contiki 2.0: the FIFOP interrupt takes the first waiting frame's header
    (10 bytes), a third frame overflows the 128 bytes, and cc2420_process, after reading the frame in
    the works, strobes SFLUSHRX: the second frame is lost with the third, and so is a fourth that
    comes while the FIFO is overflowed. The twin's other driver ("keep_queued") keeps the second."""
    sched = _scheduler()
    tmote = TMote(sched, rx_driver=mode)
    fw = Firmware(1, clock=tmote.time)
    tmote.handler = fw.process.on_datagram
    dropped = []
    tmote.on_drop.append(lambda p, why, seq: dropped.append((why, seq)))
    sched.at(0.000, lambda: tmote.receive(status(1, 500, 100, 0, MsgType.FINAL_STATUS)), name="goal")
    for k in range(5):                        # five statuses 5 ms apart, inside one 77 ms cycle
        sched.at(0.010 + 0.005 * k, lambda k=k: tmote.receive(status(1, 100 + k, 300), seq=k), name="rx")
    sched.run_until(0.6)
    c = tmote.counters
    assert (c.frames, c.queued, c.overflow, c.flushed, c.handled) == counts
    assert dropped == lost and fw.process.counters.cycles == cycles
    assert c.lost == len(lost)


def test_pisa_c_prints_what_the_listing_prints_and_waits_on_the_uart():
    """A.1.3's printfs through Contiki 2.0's slip_uart1.c putchar at 115200 baud: 109 characters a
    datagram (9.46 ms on the line, the CPU held for 107 of them), 30 before each commandToMotor."""
    from rain_twin.tmote.main_process import CYCLE_PRINT, datagram_print
    from rain_twin.hardware.uart import Uart, char_time, slip_debug_bytes

    dg = status(1, 100, 300)
    text = datagram_print(dg)
    assert text.splitlines()[0] == "172.16.0.1: 12 " and text.splitlines()[1] == "Messaggio dal robot 1 "
    assert text.splitlines()[2] == "".join(f" 0x{b:02x}" for b in dg)
    assert slip_debug_bytes(text) == 109 and slip_debug_bytes(CYCLE_PRINT) == 30
    assert 109 * char_time() == pytest.approx(9.46e-3, abs=1e-5)
    clock = ProcessClock()
    uart = Uart(clock)
    assert uart.hold("ab\n") == pytest.approx(4 * char_time())        # END '\r' a b '\n' END: the last 2 buffered
    clock.t += 1.0                                                     # the line drains
    assert uart.hold(text) == pytest.approx(107 * char_time())
    assert Uart(clock, mclk_factor=1.01).char_s == pytest.approx(char_time() / 1.01)   # the baud divides MCLK
    # the process: a cycle costs the two busy waits, the bus, the datagram's print and the cycle's print
    plain, printing = Firmware(1), Firmware(1)
    printing.process.uart = Uart(printing.clock)
    for fw in (plain, printing):
        fw.feed(status(1, 500, 100, 0, MsgType.FINAL_STATUS))
        fw.feed(dg)
        fw.clock.t += 1.0
        t0 = fw.clock.t
        fw.feed(dg)
        fw.dt = fw.clock.t - t0
    assert printing.dt - plain.dt == pytest.approx((107 + 28) * char_time(), abs=1e-6)
    assert printing.process.uart.lines[-1] == "before call commandToMotor"


def test_the_isr_table_driver_keeps_each_robots_newest_datagram_while_busy():
    """rx_driver = "isr_table" (the twin profile): nothing waits in the 128-byte FIFO; every frame
    that comes during a cycle is read into a table of each robot's newest datagram, and the process
    takes them in the order they came. A second datagram of the same robot supersedes the first."""
    sched = _scheduler()
    tmote = TMote(sched, rx_driver="isr_table")
    fw = Firmware(1, clock=tmote.time, cycle_on="own_status")
    tmote.handler = fw.process.on_datagram
    lost = []
    tmote.on_drop.append(lambda p, why, seq: lost.append((why, seq)))
    sched.at(0.000, lambda: tmote.receive(status(1, 500, 100, 0, MsgType.FINAL_STATUS)), name="goal")
    sched.at(0.005, lambda: tmote.receive(status(1, 100, 300), seq=0), name="own")       # starts a cycle
    for k, rid in enumerate((2, 3, 4, 5, 2, 6)):                                          # all inside it
        sched.at(0.010 + 0.005 * k, lambda rid=rid, k=k: tmote.receive(status(rid, 200 + 10 * k, 300), seq=k + 1),
                 name="rx")
    sched.run_until(0.5)
    c = tmote.counters
    assert (c.frames, c.overflow, c.flushed, c.superseded, c.handled) == (8, 0, 0, 1, 7)
    assert lost == [("superseded", 1)]
    assert fw.process.counters.statuses == 6 and fw.process.counters.cycles == 1
    newer = Localization.decode(status(2, 240, 300))             # robot 2's second datagram (k = 4) is the one kept
    assert fw.coac.mem.centre(2) == (newer.cx, newer.cy)


def _watched(timeout_s: float, hold_s: float = 0.0, holds: list | None = None):
    """A TMote whose main process has the fix watchdog, its etimer on the scheduler."""
    from rain_twin.tmote.main_process import WATCHDOG_PERIOD_S
    sched = _scheduler()
    tmote = TMote(sched)
    fw = Firmware(1, clock=tmote.time, fix_timeout_s=timeout_s, blind_hold_s=hold_s)
    tmote.handler = fw.process.on_datagram
    halts = []
    fw.process.on_blind_halt.append(lambda u: halts.append(tmote.time()))
    if holds is not None:
        fw.process.on_blind_hold.append(lambda u: holds.append((tmote.time(), u)))

    def etimer():
        if fw.process.blind(tmote.time()):
            tmote.post(fw.process.on_timer)
    sched.every(WATCHDOG_PERIOD_S, etimer, name="etimer")
    return sched, tmote, fw, halts


def test_the_fix_watchdog_halts_a_robot_whose_own_fixes_stop_and_not_one_that_hears_them():
    """fix_timeout_s (a deviation: pisa.c has no watchdog): HALT once the own status is older
    than the timeout while the motors were told to move; every own status keeps it quiet."""
    sched, tmote, fw, halts = _watched(2.0)
    sched.at(0.0, lambda: tmote.receive(status(1, 500, 100, 0, MsgType.FINAL_STATUS)), name="goal")
    for k in range(30):                           # 3 s of own fixes at 10 Hz, then the camera loses it
        sched.at(0.01 + 0.1 * k, lambda: tmote.receive(status(1, 100, 300)), name="rx")
    sched.run_until(4.5)
    assert fw.process.counters.cycles == 30 and halts == []       # 2.9 s + 2 s: not yet
    sched.run_until(6.0)
    last_fix = 0.01 + 0.1 * 29
    assert len(halts) == 1 and last_fix + 2.0 < halts[0] <= last_fix + 2.0 + 0.125 + 0.01
    assert fw.process.last_command == State.HALT and fw.process.counters.blind_halts == 1
    assert fw.motor.writes[-1][:2] == b"\x7d\x12" and fw.process.last_u == (0, 0)   # REMOTE 0, 0
    sched.run_until(10.0)
    assert len(halts) == 1                         # halted: the watchdog has nothing more to do
    tmote.receive(status(1, 100, 300))             # back in view: the COAC drives again
    sched.run_until(10.2)
    assert fw.process.counters.cycles == 31 and fw.process.last_command != State.HALT


def test_the_watchdog_holds_a_blind_robot_before_it_halts_it():
    """blind_hold_s (a deviation): once the own status is older than the hold, HOLD, the move that
    keeps the reserved disc still, sent once; the timeout's HALT later; an own status drives again."""
    from rain_twin.tmote.motor_stub import wheel_bytes
    holds: list = []
    sched, tmote, fw, halts = _watched(2.0, 0.5, holds)
    sched.at(0.0, lambda: tmote.receive(status(1, 500, 300, 0, MsgType.FINAL_STATUS)), name="goal")
    for k in range(30):                           # facing its goal straight ahead: STRAIGHT, then the fixes stop
        sched.at(0.01 + 0.1 * k, lambda: tmote.receive(status(1, 100, 300)), name="rx")
    last_fix = 0.01 + 0.1 * 29
    sched.run_until(last_fix + 0.49)
    assert fw.process.last_command == State.STRAIGHT and holds == [] and halts == []
    sched.run_until(last_fix + 1.5)
    assert len(holds) == 1 and last_fix + 0.5 < holds[0][0] <= last_fix + 0.5 + 0.125 + 0.01
    assert holds[0][1] == wheel_bytes(State.HOLD) and fw.process.last_command == State.HOLD
    assert fw.process.counters.blind_holds == 1 and halts == []
    sched.run_until(6.0)
    assert len(holds) == 1 and len(halts) == 1 and last_fix + 2.0 < halts[0] <= last_fix + 2.0 + 0.125 + 0.01
    assert fw.process.last_command == State.HALT and fw.process.counters.blind_halts == 1
    tmote.receive(status(1, 100, 300))            # back in view: the COAC drives again
    sched.run_until(6.2)
    assert fw.process.counters.cycles == 31 and fw.process.last_command == State.STRAIGHT


def test_the_hold_waits_for_its_guard_and_a_robot_with_nobody_in_its_path_drives_on():
    """blind_guard(command, horizon): the hold only where the guard says the blind drive would carry
    the disc onto another robot's (engine/robot.py: the COAC's blind_drive_overlaps); asked at every
    etimer with the last command and the drive from the last own status to BLIND_LOOKAHEAD_S ahead."""
    from rain_twin.tmote.main_process import BLIND_LOOKAHEAD_S
    holds: list = []
    asked: list = []
    clear = {"path": True}
    sched, tmote, fw, halts = _watched(2.0, 0.5, holds)

    def guard(command, horizon):
        asked.append((command, horizon, tmote.time()))
        return not clear["path"]
    fw.process.blind_guard = guard
    sched.at(0.0, lambda: tmote.receive(status(1, 500, 300, 0, MsgType.FINAL_STATUS)), name="goal")
    sched.at(0.01, lambda: tmote.receive(status(1, 100, 300)), name="rx")
    sched.run_until(1.5)
    last = fw.process.last_own_t
    assert holds == [] and len(asked) >= 6 and {c for c, _, _ in asked} == {State.STRAIGHT}
    assert all(h == pytest.approx(now - last + BLIND_LOOKAHEAD_S) for _, h, now in asked)
    assert BLIND_LOOKAHEAD_S == pytest.approx(0.125 + 0.1 + 0.05 / 0.3)
    clear["path"] = False                          # another robot's disc comes into the path
    sched.run_until(1.8)
    assert len(holds) == 1 and fw.process.last_command == State.HOLD
    sched.run_until(3.0)
    assert len(halts) == 1                         # the timeout halts it as before


def test_a_robot_driving_with_no_own_status_yet_holds_without_asking_the_guard():
    """A plug-in COAC can set its own robot recognised and drive before any own status: there is no
    own pose to draw a blind path from, so the hold comes unasked (the guard once got an infinite
    horizon, and a straight drive's path an OverflowError)."""
    sched, tmote, fw, halts = _watched(0.0, 0.5)

    def guard(command, horizon):
        raise AssertionError("asked with no own pose")
    fw.process.blind_guard = guard
    fw.process.last_command = int(State.STRAIGHT)
    assert fw.process.last_own_t is None
    assert fw.process.blind_command(1.0) == State.HOLD


def test_a_hold_without_a_timeout_holds_until_a_fix_and_the_stages_are_ordered():
    holds: list = []
    sched, tmote, fw, halts = _watched(0.0, 0.5, holds)
    sched.at(0.0, lambda: tmote.receive(status(1, 500, 300, 0, MsgType.FINAL_STATUS)), name="goal")
    sched.at(0.01, lambda: tmote.receive(status(1, 100, 300)), name="rx")
    fw.process.blind_guard = lambda command, horizon: True
    sched.run_until(20.0)
    assert len(holds) == 1 and halts == [] and fw.process.last_command == State.HOLD
    for hold, timeout in ((1.0, 1.0), (2.0, 1.0), (-0.1, 0.0)):
        with pytest.raises(ValueError, match="blind_hold_s"):
            Firmware(1, fix_timeout_s=timeout, blind_hold_s=hold)


def test_without_a_timeout_the_last_command_stands_as_in_pisa_c():
    sched, tmote, fw, halts = _watched(0.0)
    sched.at(0.0, lambda: tmote.receive(status(1, 500, 100, 0, MsgType.FINAL_STATUS)), name="goal")
    sched.at(0.01, lambda: tmote.receive(status(1, 100, 300)), name="rx")
    sched.run_until(20.0)
    assert halts == [] and fw.process.last_command in (State.STRAIGHT, State.HOLD, State.ROLL2)
    with pytest.raises(ValueError, match="fix_timeout_s"):
        Firmware(1, fix_timeout_s=-1.0)


def test_a_posted_event_waits_for_the_running_process_and_goes_before_queued_frames():
    sched = _scheduler()
    tmote = TMote(sched)
    order = []

    def handler(data):
        from rain_twin.sim.contiki import Wait
        order.append(("frame", round(tmote.time(), 4)))
        yield Wait(0.05)

    def event():
        order.append(("event", round(tmote.time(), 4)))
        return
        yield

    tmote.handler = handler
    sched.at(0.0, lambda: tmote.receive(b"\x01"), name="rx")
    sched.at(0.01, lambda: tmote.receive(b"\x02"), name="rx")
    sched.at(0.02, lambda: tmote.post(event), name="etimer")
    sched.run_until(0.2)
    assert order == [("frame", 0.0), ("event", 0.05), ("frame", 0.05)]
