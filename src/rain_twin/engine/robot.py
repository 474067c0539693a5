"""One whole RAiN2 on the twin: TMote firmware, I2C bus, three PSoCs, wheels, IR, radio.

:class:`Robot` assembles the stack of Fig. 4.1-4.2 for one robot of a compiled
:class:`~rain_twin.world.assembly.World` and hangs it on the scheduler and the radio:

    radio --> TMote (CC2420 RX FIFO, pudp_process)  --CRTK-->  COAC stub / Motor stub
              I2C bus (100 kbit/s): 0x10 PSoC_GRP, 0x11 PSoC_APF (+ IR mux/ADC, 67 ms PWM
              interrupt from power-on), 0x12 PSoC_MOTOR (+ 100 ms Timer_Integrazione, wheels)

:class:`~rain_twin.hardware.tmote.TMote` (the TMote's CPU and the CC2420's RX FIFO) runs
the main process on the scheduler.

:class:`TruthLocaliser` is a stand-in for the visual server: it broadcasts each robot's
true pose at a fixed rate (perfect localisation), and FINAL_STATUS goals.

Everything a logger needs is a plain attribute or an observer list; no MCAP here.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from rain_twin.core import units
from rain_twin.core.protocol import I2CAddress, Localization, MsgType, State
from rain_twin.hardware.i2c import STANDARD_MODE_BPS, I2CBus, I2CRecord
from rain_twin.hardware.ir import IrArray
from rain_twin.hardware.motor import WheelDrive
from rain_twin.hardware.radio import DEFAULT_JITTER_S, DEFAULT_LATENCY_S, RadioMedium
from rain_twin.hardware.tmote import CC2420_RXFIFO_BYTES, TMote
from rain_twin.hardware.uart import Uart
from rain_twin.psoc.psoc_apf import PWM_PERIOD_S, PsocApf
from rain_twin.psoc.psoc_grp import PsocGrp
from rain_twin.psoc.psoc_motor import PsocMotor
from rain_twin.sim.scheduler import Scheduler
from rain_twin.sim.timer import SchedulerTimer
from rain_twin.tmote.coac import (
    BUSY_WAIT_S,
    COAC_RS_PX,
    CoacApfOnly,
    CoacGrpObstacle,
    CoacMemory,
    CoacStub,
)
from rain_twin.tmote.crtk import BindEvent, Runtime
from rain_twin.tmote.main_process import COAC_COMPONENT, MOTOR_COMPONENT, WATCHDOG_PERIOD_S, PudpProcess
from rain_twin.tmote.escape import motion_on
from rain_twin.tmote.motor_stub import REMOTE_COMPONENT, WHEEL_TABLES, MotorStub, RemoteMotorStub
from rain_twin.plugins import build_coac
from rain_twin.world.assembly import World

# The last few records a robot keeps in memory for tests and quick looks (the MCAP log
# holds them all): bounded, so a long run's memory does not grow with its length.
HISTORY_LEN = 2000

# Names the alternative COACs are registered under in each robot's runtime.
COAC_APF_ONLY = "coac_apf_only"
COAC_GRP_OBSTACLE = "coac_grp_obstacle"
COAC_VARIANTS = (COAC_COMPONENT, COAC_APF_ONLY, COAC_GRP_OBSTACLE)


@dataclass(frozen=True)
class PidSample:
    """One PSoC_MOTOR interrupt, for the logger: refs, measured ticks, duties, per side."""

    t: float
    ref: tuple[int, int]        # (DX, SX) RifVel, ticks / 100 ms
    ticks: tuple[int, int]      # MisuraEncoder
    duty: tuple[int, int]       # PWM8 pulse width, signed by the L298 direction pins (- reverse, 0 coast or brake)


class Robot:
    """A RAiN2's full stack on the twin, for ``robot_id`` of ``world``.

    ``rng`` is this robot's generator of the run's tree (IR noise and, when the robot
    is on a radio, its receiver's loss/jitter come from children spawned from it).
    ``radio`` may be None (feed datagrams with :meth:`receive`). ``touch_margin_cm`` (default
    0, the thesis) makes the COAC and the GRP count discs as touching below
    ``2(R_C+R_s) + margin``, to cover the reaction delay (docs/design/firmware.md, the TMote side).
    ``wheel_table`` (``"thesis"`` or ``"grp_radii"``) picks the Motor stub's table and
    ``coac_cycle_on`` (``"every_status"``, pisa.c, or ``"own_status"``) when the main process
    runs a COAC cycle; the alternatives are listed deviations (tmote/motor_stub.py,
    tmote/main_process.py). ``coac_kwargs`` go to every COAC variant (e.g. ``apf_veto``,
    tmote/coac.py). ``rx_driver`` is the CC2420 receive path
    (hardware/tmote.py: ``"contiki_2007"``, Contiki 2.0's, ``"keep_queued"`` or ``"isr_table"``),
    ``uart_printf`` whether the main process prints what pisa.c prints (hardware/uart.py),
    ``mclk_factor`` this TMote's MCLK over its nominal 2.4576 MHz (its busy waits and its UART
    scale with it; sim/timing.py). The APF's PWM interrupt runs from power-on (construction
    time) every 67 ms; the PID timer starts with the first non-zero REMOTE.
    """

    def __init__(self, world: World, scheduler: Scheduler, robot_id: int, *,
                 rng: np.random.Generator, radio: RadioMedium | None = None,
                 loss: float = 0.0, latency_s: float = DEFAULT_LATENCY_S,
                 jitter_s: float = DEFAULT_JITTER_S, i2c_bitrate: int = STANDARD_MODE_BPS,
                 apf_kwargs: dict | None = None, grp_kwargs: dict | None = None,
                 motor_kwargs: dict | None = None, coac_kwargs: dict | None = None,
                 rx_fifo_bytes: int = CC2420_RXFIFO_BYTES, touch_margin_cm: float = 0.0,
                 wheel_table: str = "thesis", coac_cycle_on: str = "every_status",
                 extra_coacs: Mapping[str, type] | None = None, rx_driver: str = "keep_queued",
                 uart_printf: bool = False, mclk_factor: float = 1.0,
                 fix_timeout_s: float = 0.0, blind_hold_s: float = 0.0) -> None:
        self.world = world
        self.scheduler = scheduler
        self.robot_id = robot_id
        self.name = f"rain{robot_id}"
        ir_rng, radio_rng = rng.spawn(2)
        model, data = world.model, world.data

        # --- the TMote, its bus and its components
        self.runtime = Runtime(clock=lambda: scheduler.now)
        self.tmote = TMote(scheduler, name=f"{self.name}/tmote", rx_fifo_bytes=rx_fifo_bytes,
                           rx_driver=rx_driver)
        self.mclk_factor = float(mclk_factor)
        self.uart = Uart(self.tmote.time, mclk_factor=self.mclk_factor) if uart_printf else None
        self.bus = I2CBus(self.tmote.time, bitrate=i2c_bitrate)
        self.i2c_records: deque[I2CRecord] = deque(maxlen=HISTORY_LEN)
        self.bus.subscribe(self.i2c_records.append)

        # --- the three PSoCs and what they drive
        self.wheels = WheelDrive.attach(model, data, robot_id)
        self.ir = IrArray(model, data, robot_id, ir_rng, scheduler)
        self.apf = PsocApf(self.ir, **(apf_kwargs or {}))
        # A touching margin widens, consistently, the COAC's neighbour test (RS) and
        # PSoC_GRP's touching distance: discs "touch" below 2(R_C+R_s) + margin.
        self.touch_margin_cm = float(touch_margin_cm)
        gk = dict(grp_kwargs or {})
        if self.touch_margin_cm:
            gk.setdefault("rs_cm", units.R_S_CM + self.touch_margin_cm / 2)
        self.grp = PsocGrp(**gk)
        self.pid_timer = SchedulerTimer(scheduler, units.PID_PERIOD_S, self._pid_isr, name=f"{self.name}/pid")
        self.motor = PsocMotor(self.wheels, self.pid_timer, **(motor_kwargs or {}))
        self.pid_samples: deque[PidSample] = deque(maxlen=HISTORY_LEN)
        self.on_pid: list[Callable[[PidSample], None]] = []
        self.bus.attach(I2CAddress.GRP, self.grp)
        self.bus.attach(I2CAddress.APF, self.apf)
        self.bus.attach(I2CAddress.MOTOR, self.motor)
        self.apf_task = scheduler.every(PWM_PERIOD_S, self.apf.PWM_interrupt, name=f"{self.name}/apf_pwm")
        self.ir.reader = self.apf_task      # the only ADC read: measurements after its next run go uncast

        # --- CRTK: the COAC variants share one memory, so a rebind keeps goal and tables
        self.coac_memory = CoacMemory()
        ck = dict(coac_kwargs or {})
        ck.setdefault("busy_wait_s", BUSY_WAIT_S / self.mclk_factor)   # the nop loop runs on MCLK
        if self.touch_margin_cm:
            ck.setdefault("rs_px", COAC_RS_PX + self.touch_margin_cm * units.PX_PER_CM)
        if ck.get("apf_escape", "none") != "none":
            ck.setdefault("wheel_table", wheel_table)     # the follow's wheel test reads the stub's table
        self.coacs = {
            COAC_COMPONENT: CoacStub(self.bus, self.coac_memory, **ck),
            COAC_APF_ONLY: CoacApfOnly(self.bus, self.coac_memory, **ck),
            COAC_GRP_OBSTACLE: CoacGrpObstacle(self.bus, self.coac_memory, **ck),
        }
        self.coac_kwargs = ck        # a COAC named only later (a rebind) is built with these too
        for cname, cls in (extra_coacs or {}).items():     # plug-ins (rain_twin.plugins), same memory
            self.coacs[cname] = build_coac(cls, self.bus, self.coac_memory, ck, cname)
        for cname, comp in self.coacs.items():
            self.runtime.register(comp, cname)
        self.motor_stub = MotorStub(self.bus, table=wheel_table)
        self.runtime.register(self.motor_stub, MOTOR_COMPONENT)
        self.remote_stub: RemoteMotorStub | None = None     # remote mode's, made on first use
        self.process = PudpProcess(self.runtime, robot_id, cycle_on=coac_cycle_on, uart=self.uart,
                                   fix_timeout_s=fix_timeout_s, clock=self.tmote.time, blind_hold_s=blind_hold_s,
                                   blind_guard=self._blind_drive_overlaps)
        self.blind_motion = motion_on(WHEEL_TABLES[wheel_table])    # the hold's guard: this robot's wheel table
        self.tmote.handler = self.process.on_datagram
        self.commands: deque[tuple[float, int]] = deque(maxlen=HISTORY_LEN)   # (time, state sent to the motors)
        self.process.on_cycle.append(lambda cmd, u: self.commands.append((self.tmote.time(), cmd)))
        self.process.on_blind_halt.append(lambda u: self.commands.append((self.tmote.time(), int(State.HALT))))
        self.process.on_blind_hold.append(lambda u: self.commands.append((self.tmote.time(), int(State.HOLD))))
        self.watchdog_task = None
        if fix_timeout_s or blind_hold_s:
            # the watchdog's etimer: the event is posted only when its test holds, so the TMote's
            # timing is the same as without it while the fixes come
            self.watchdog_task = scheduler.every(
                WATCHDOG_PERIOD_S, self._watchdog, name=f"{self.name}/fix_watchdog")

        self.on_datagram: list[Callable[[bytes], None]] = []   # every frame the radio hands this TMote
        # every frame for this TMote that never reached its process: (payload, reason, the radio's
        # frame seq); reason "radio" (lost on the air), "overflow", "flush" or "superseded" (its receive path)
        self.on_rx_lost: list[Callable[[bytes, str, int], None]] = []
        self.tmote.on_drop.append(self._rx_lost)
        self.radio = radio
        self.receiver = None
        if radio is not None:
            self.receiver = radio.attach(self.name, self.receive, loss=loss, latency_s=latency_s,
                                         jitter_s=jitter_s, rng=radio_rng, frame_seq=True,
                                         on_lost=lambda p, seq: self._rx_lost(p, "radio", seq))

    # --- inputs ---------------------------------------------------------------------------------
    def receive(self, payload: bytes, seq: int = -1) -> None:
        """A frame reaches this robot's TMote (radio callback; ``seq`` the radio's frame number)."""
        for hook in self.on_datagram:
            hook(payload)
        self.tmote.receive(payload, seq)

    def _blind_drive_overlaps(self, command: int, horizon_s: float) -> bool:
        """``blind_hold_s``'s guard: the bound COAC's :meth:`~rain_twin.tmote.coac.CoacBase.blind_drive_overlaps`
        on this robot's wheel table; a plug-in COAC without it: True (hold)."""
        coac = self.coacs.get(self.process.rec.bound_to or "")
        test = getattr(coac, "blind_drive_overlaps", None)
        return True if test is None else bool(test(command, horizon_s, self.blind_motion))

    def _watchdog(self) -> None:
        if self.process.blind(self.tmote.time()):
            self.tmote.post(self.process.on_timer)

    def _rx_lost(self, payload: bytes, reason: str, seq: int) -> None:
        for hook in self.on_rx_lost:
            hook(payload, reason, seq)

    def rebind_coac(self, name: str) -> BindEvent:
        """Dynamic rebinding (Fig. 3.6): ``connect(name, &rec)`` while the robot runs."""
        self.runtime.connect(name, self.process.rec)
        return self.runtime.events[-1]

    def drive_remote(self, dxv: int, sxv: int) -> None:
        """Remote mode: the main process's motor receptacle ``rec1`` rebound (Fig. 3.6) to a
        :class:`~rain_twin.tmote.motor_stub.RemoteMotorStub` holding these REMOTE speed bytes,
        and an event posted to the main process that writes them to PSoC_MOTOR at once
        through ``rec1.commandToMotor``; every later COAC cycle writes them again."""
        if self.remote_stub is None:
            self.remote_stub = RemoteMotorStub(self.bus)
            self.runtime.register(self.remote_stub, REMOTE_COMPONENT)
        if self.process.rec1.bound_to != REMOTE_COMPONENT:
            self.runtime.connect(REMOTE_COMPONENT, self.process.rec1)
        self.remote_stub.set_speed_bytes(dxv, sxv)
        rec1 = self.process.rec1

        def remote_event():
            yield from rec1.commandToMotor(int(State.HALT))   # the remote stub writes the hand's bytes
        self.tmote.post(remote_event)

    def release_remote(self) -> None:
        """Back from remote mode: ``rec1`` bound to the wheel-table Motor stub again."""
        if self.process.rec1.bound_to == REMOTE_COMPONENT:
            self.runtime.connect(MOTOR_COMPONENT, self.process.rec1)

    @property
    def coac(self):
        """The COAC component the main process's receptacle is bound to now."""
        return self.runtime.get(self.process.rec.bound_to)

    # --- what the logger reads -----------------------------------------------------------------------
    def pose(self) -> tuple[float, float, float]:
        return self.world.pose(self.robot_id)

    def disc_centre(self) -> tuple[float, float]:
        """The reserved-disc centre in the world (m), as the firmware frame puts it."""
        return disc_centre_world(*self.pose())

    @property
    def last_command(self) -> int | None:
        return self.process.last_command

    @property
    def ir_bytes(self) -> tuple[int, ...]:
        return tuple(self.apf.outBuffer[:5])

    def _pid_isr(self) -> None:
        self.motor.Timer_interrupt()
        dx, sx = self.motor.DX, self.motor.SX
        s = PidSample(self.scheduler.now, (dx.RifVel, sx.RifVel), (dx.MisuraEncoder, sx.MisuraEncoder),
                      (signed_duty(dx.tmp, dx.pins), signed_duty(sx.tmp, sx.pins)))
        self.pid_samples.append(s)
        for hook in self.on_pid:
            hook(s)


def signed_duty(pulse_width: int, pins: tuple[bool, bool]) -> int:
    """A wheel's PWM duty signed by its L298 inputs: + forward (1,0), - reverse (0,1), 0 coast or brake."""
    if pins == (True, False):
        return int(pulse_width)
    if pins == (False, True):
        return -int(pulse_width)
    return 0


def disc_centre_world(x: float, y: float, theta: float, r_c_cm: float = units.R_C_CM) -> tuple[float, float]:
    """World reserved-disc centre of a robot at world pose (m, rad): :func:`units.reserved_disc_centre_world`."""
    cx, cy = units.reserved_disc_centre_world(x, y, theta, r_c_cm)
    return float(cx), float(cy)


class TruthLocaliser:
    """A perfect visual server: every ``period_s`` it broadcasts each robot's true pose.

    Datagrams come from :meth:`Localization.from_world_pose` on :meth:`World.pose`, one per
    robot in id order each period. ``goals`` maps a robot id to a world goal pose
    (x, y, theta); :meth:`send_goals` broadcasts their FINAL_STATUS datagrams.
    """

    def __init__(self, world: World, scheduler: Scheduler, radio: RadioMedium, *,
                 period_s: float = 0.1, robot_ids: tuple[int, ...] | None = None,
                 goals: dict[int, tuple[float, float, float]] | None = None,
                 phase_s: float | None = None) -> None:
        self.world = world
        self.scheduler = scheduler
        self.radio = radio
        self.robot_ids = tuple(robot_ids if robot_ids is not None else world.robot_ids)
        self.goals = dict(goals or {})
        self.sent = 0
        self.task = scheduler.every(period_s, self.tick, name="truth_localiser", phase_s=phase_s)

    def send_goals(self) -> None:
        for rid, (x, y, th) in self.goals.items():
            self.radio.broadcast(Localization.from_world_pose(rid, x, y, th, MsgType.FINAL_STATUS).encode())

    def tick(self) -> None:
        for rid in self.robot_ids:
            x, y, th = self.world.pose(rid)
            self.radio.broadcast(Localization.from_world_pose(rid, x, y, th).encode())
            self.sent += 1

    def stop(self) -> None:
        self.task.cancel()
