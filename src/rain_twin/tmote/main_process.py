"""The TMote's main process ``pudp_process`` (listing A.1.3, ``pisa.c``).

At start it connects its receptacles -- ``rec`` to the component ``"cac"`` (icoac) and
``rec1`` to ``"motor"`` (imotor) -- and calls ``COAC_initParam(robot_id, 8)``. Then, for
every UDP datagram on port 1010 (:meth:`PudpProcess.on_datagram`, a process):

* ``countMes = (countMes + 1) % 500``; at 0 the recognised mask is cleared;
* FINAL_STATUS for this robot -> ``COAC_setGoalInt(data + 1, 10, len - 1)``;
* any other status -> ``COAC_robPositionInt(id, data, len)``, and if this robot itself is
  recognised, ``command = COAC_start()`` then ``commandToMotor(command)``;
* a FINAL_STATUS for another robot is ignored, as in the C.

With a ``uart`` (the thesis profile's ``uart_printf``), the process prints what pisa.c prints:
for every datagram ``printf("%d.%d.%d.%d: %d \n", src..., uip_len)``,
``printf("Messaggio dal robot %d \n", robotInMess)``, each byte as ``printf(" 0x%02x")`` and a
``printf("\n")``; before each ``commandToMotor``, ``printf("before call commandToMotor\n")``
(the ``DBG()`` prints are compiled out). On the sky platform ``putchar`` waits on the UART
(hardware/uart.py): 109 characters a datagram, 9.5 ms; 30 a cycle, 2.6 ms. Without one, the
prints cost nothing (a build without them).

``cycle_on="own_status"`` (DEVIATION, opt-in) runs the COAC cycle only on this robot's own
status datagrams; the others' are stored (``COAC_robPositionInt``) without a cycle. pisa.c
runs a 77 ms cycle on *every* status, so a TMote can serve ~1.3 datagrams per 100 ms: with
R robots at 10 Hz it falls behind from R = 2 on, and the RX FIFO drops datagrams -- with
two robots (two_agents_three_obstacles) about a third of each robot's own
(docs/design/firmware.md, the TMote side).

``fix_timeout_s`` (DEVIATION, opt-in; 0 = pisa.c, which has none) is a watchdog on the robot's
own fixes: pisa.c commands the motors only when a datagram comes, so a robot the camera no
longer sees keeps its last command for ever and drives off the floor on it. With a timeout an
etimer (:data:`WATCHDOG_PERIOD_S`, Contiki's ``etimer_set`` in ``PROCESS_WAIT_EVENT``) wakes the
process; if the last own status is older than the timeout and the motors were last told to move,
:meth:`PudpProcess.on_timer` sends HALT through ``commandToMotor`` (counter ``blind_halts``). The
next own status runs a COAC cycle as before, so a robot that comes back into view goes on.

``blind_hold_s`` (DEVIATION, opt-in; 0 = none) is the watchdog's first stage: once the last own
status is older than it and the motors were last told to drive (not HOLD), the same etimer sends
HOLD (counter ``blind_holds``), the GRP's one move that keeps the robot's reserved disc where it is
(§2.1: HOLD turns on the R_C circle about the disc's centre), if ``blind_guard(command, horizon_s)``
says that driving on blind would carry the disc onto another robot's (no guard: always). The
horizon runs from the last own status to BLIND_LOOKAHEAD_S from now, and the test is repeated at
every etimer: a robot holds when its disc is about to reach another's. A robot with nobody on its
path drives on, as pisa.c does, and may come back into view. ``fix_timeout_s``, if set, still
halts the robot later. The next own status runs a COAC cycle as before.

The radio side (the uIP buffer, the CC2420 FIFO, what happens while this process is busy)
is the TMote CPU model's: :class:`rain_twin.hardware.tmote.TMote`. Deviations are listed in
docs/design/firmware.md, the TMote side.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from rain_twin.core import units
from rain_twin.core.errors import PluginError, exception_text
from rain_twin.core.errors import value_text as _shown
from rain_twin.core.protocol import MAX_ROBOTS, SERVER_IP, Localization, MsgType, ProtocolError, State
from rain_twin.sim.contiki import Process, Wait
from rain_twin.tmote.coac import ICOAC, MOTION_STATES
from rain_twin.tmote.crtk import Receptacle, Runtime
from rain_twin.tmote.motor_stub import IMOTOR

GOAL_THRESHOLD = 10          # CAC_setGoalInt((data+1), 10, uip_len-1): cm
NUM_ROBOTS = 8               # CAC_initParam(.., 8)
COUNT_MES_PERIOD = 500       # countMes = (countMes+1) % 500
COAC_COMPONENT = "cac"       # INVOKE("crtk", crtk, connect("cac", &rec))
MOTOR_COMPONENT = "motor"    # INVOKE("crtk", crtk, connect("motor", &rec1))
CYCLE_ON = ("every_status", "own_status")   # pisa.c; a listed deviation (see the module docstring)
# the watchdog's etimer: CLOCK_SECOND / 8 on the sky (Contiki 2.1 platform/sky/contiki-conf.h:
# CLOCK_CONF_SECOND 64, so 8 ticks)
WATCHDOG_PERIOD_S = 8 / 64
# blind_hold_s: how far ahead of now the hold's guard looks along the blind drive. A HOLD sent at the
# next etimer reaches the wheels at the next PID sample, and the disc moves about 5 cm more while the
# robot slows into HOLD (grp_radii, docs/design/firmware.md): 0.125 + 0.1 + 0.05 / 0.3 = 0.39 s.
HOLD_SLOWING_M = 0.05
BLIND_LOOKAHEAD_S = WATCHDOG_PERIOD_S + units.PID_PERIOD_S + HOLD_SLOWING_M / units.CRUISE_SPEED_MPS


class Printer(Protocol):
    """What pisa.c's printf reaches: the TMote's UART (hardware/uart.Uart)."""

    def write(self, text: str) -> Process[None]: ...


def datagram_print(data: bytes, src: tuple[int, int, int, int] = SERVER_IP) -> str:
    """What pisa.c prints on receiving ``data`` (its three printf lines, before any decision)."""
    robot = data[0] if data else 0
    return (f"{src[0]}.{src[1]}.{src[2]}.{src[3]}: {len(data)} \n"
            f"Messaggio dal robot {robot} \n"
            + "".join(f" 0x{b:02x}" for b in data) + "\n")


CYCLE_PRINT = "before call commandToMotor\n"


@dataclass
class DatagramCounters:
    """What the process saw: every datagram handed to it, and what it did with each."""

    received: int = 0
    malformed: int = 0          # wrong length, unknown MT, id outside 1..8: dropped
    goals: int = 0              # FINAL_STATUS for this robot
    foreign_goals: int = 0      # FINAL_STATUS for another robot (ignored)
    statuses: int = 0           # status datagrams stored
    cycles: int = 0             # COAC_start + commandToMotor runs
    mask_resets: int = 0        # recognised mask cleared (countMes wrapped)
    blind_halts: int = 0        # fix_timeout_s: HALTs sent because the own fixes stopped
    blind_holds: int = 0        # blind_hold_s: HOLDs sent because the own fixes stopped


class PudpProcess:
    """``PROCESS(pudp_process, "pudp process")``: the localisation handler of one robot.

    ``crtk`` is the robot's runtime, in which ``"cac"`` and ``"motor"`` are registered.
    ``robot_id`` is this robot's id (DEVIATION: pisa.c hard-codes ``CAC_initParam(0x01, 8)``,
    so every robot believed it was robot 1). ``cycle_on`` is ``"every_status"`` (pisa.c) or
    ``"own_status"`` (a listed deviation: cycles only on this robot's own status). ``on_cycle``
    hooks get ``(command, u)`` after each COAC cycle.
    """

    def __init__(self, crtk: Runtime, robot_id: int, num_robots: int = NUM_ROBOTS,
                 goal_threshold: int = GOAL_THRESHOLD, cycle_on: str = "every_status",
                 uart: Printer | None = None, fix_timeout_s: float = 0.0,
                 clock: Callable[[], float] | None = None, blind_hold_s: float = 0.0,
                 blind_guard: Callable[[int, float], bool] | None = None) -> None:
        if not 1 <= robot_id <= MAX_ROBOTS:
            raise ValueError(f"robot id {robot_id} outside 1..{MAX_ROBOTS} (the COAC's bit masks)")
        if cycle_on not in CYCLE_ON:
            raise ValueError(f"cycle_on {cycle_on!r}: expected one of {', '.join(CYCLE_ON)}")
        if fix_timeout_s < 0 or (fix_timeout_s and clock is None):
            raise ValueError(f"fix_timeout_s {fix_timeout_s!r}: expected >= 0 s, and a clock with a timeout")
        if blind_hold_s < 0 or (blind_hold_s and clock is None) or (fix_timeout_s and blind_hold_s >= fix_timeout_s):
            raise ValueError(f"blind_hold_s {blind_hold_s!r}: expected >= 0 s, below fix_timeout_s "
                             f"({fix_timeout_s!r} s) when that is set, and a clock with a hold")
        self.cycle_on = cycle_on
        self.uart = uart
        self.fix_timeout_s = float(fix_timeout_s)
        self.blind_hold_s = float(blind_hold_s)
        self.blind_guard = blind_guard
        self.clock = clock
        self.last_own_t: float | None = None     # the TMote's time of the last own status handled
        self.robot_id = robot_id
        self.num_robots = num_robots
        self.goal_threshold = goal_threshold
        self.rec = Receptacle(ICOAC, label=f"rain{robot_id}/rec")
        self.rec1 = Receptacle(IMOTOR, label=f"rain{robot_id}/rec1")
        self.countMes = 0
        self.counters = DatagramCounters()
        self.last_command: int | None = None
        self.last_u: tuple[int, int] | None = None
        self.on_cycle: list[Callable[[int, tuple[int, int]], None]] = []
        self.on_blind_halt: list[Callable[[tuple[int, int]], None]] = []
        self.on_blind_hold: list[Callable[[tuple[int, int]], None]] = []
        # PROCESS_BEGIN(): connect, initParam, bind UDP 1010
        crtk.connect(COAC_COMPONENT, self.rec)
        crtk.connect(MOTOR_COMPONENT, self.rec1)
        self._coac_call("COAC_initParam", robot_id, num_robots)

    def on_datagram(self, data: bytes) -> Process[None]:
        """One ``tcpip_event`` with new data: the body of the ``while(1)`` loop."""
        data = bytes(data)
        c = self.counters
        c.received += 1
        if self.uart is not None:
            yield from self.uart.write(datagram_print(data))
        self.countMes = (self.countMes + 1) % COUNT_MES_PERIOD
        if self.countMes == 0:
            # DEVIATION: the C zeroes its local copy recognizedBots, which the next
            # CAC_robotRecognized overwrites, so nothing was ever cleared. The twin clears
            # the COAC's mask through the interface it has: COAC_initParam resets
            # recognized and neighbours (and the centre table; the goal stays).
            self._coac_call("COAC_initParam", self.robot_id, self.num_robots)
            c.mask_resets += 1
        try:
            loc = Localization.decode(data)
        except ProtocolError:
            # DEVIATION: the C reads whatever uip_len bytes came; the twin drops it.
            c.malformed += 1
            return
        bot = self._coac_call("COAC_robotIdentification")
        if loc.robot_id == bot and loc.mt == MsgType.FINAL_STATUS:
            c.goals += 1
            yield from self._coac_process("COAC_setGoalInt", data[1:], self.goal_threshold, len(data) - 1)
        elif loc.mt != MsgType.FINAL_STATUS:
            c.statuses += 1
            self._coac_call("COAC_robPositionInt", loc.robot_id, data, len(data))
            recognized = self._coac_call("COAC_robotRecognized")
            if loc.robot_id == bot and self.clock is not None:
                self.last_own_t = self.clock()
            if self.cycle_on == "own_status" and loc.robot_id != bot:
                return              # DEVIATION: stored above; no cycle on another robot's status
            if 1 <= bot <= MAX_ROBOTS and recognized & (1 << (bot - 1)):
                command = yield from self._coac_process("COAC_start")
                if self.uart is not None:
                    yield from self.uart.write(CYCLE_PRINT)
                u = yield from self.rec1.commandToMotor(command)
                c.cycles += 1
                self.last_command = int(command)
                self.last_u = u
                for hook in self.on_cycle:
                    hook(int(command), u)
        else:
            c.foreign_goals += 1

    def _coac_process(self, op: str, *args: Any) -> Process[Any]:
        """``yield from`` the bound COAC's process ``op`` (``INVOKE(rec, icoac, op(..))``), checked
        as the TMote runs it: a result that is no process, or a yield that is not a
        :class:`~rain_twin.sim.contiki.Wait`, is the COAC's fault, a PluginError naming its class
        and file (a plug-in's, rain_twin.plugins; the built-ins never do either), as is what a
        plug-in's process raises."""
        fn = getattr(self.rec, op)
        proc = self._coac_call(op, *args)
        if not inspect.isgenerator(proc):
            raise PluginError(f"robot {self.robot_id}: {_coac_name(fn)}: {op} returned {_shown(proc)}, not a "
                              f"process: it must be a generator function that yields rain_twin.sim.contiki.Wait "
                              f"(or `yield from` the bus) and returns its result")
        while True:
            try:
                item = next(proc)        # the TMote resumes with next(): nothing is ever sent in
            except StopIteration as stop:
                return stop.value
            except KeyboardInterrupt:
                raise
            except BaseException as exc:
                if not _is_plugin(fn):
                    raise
                raise PluginError(f"robot {self.robot_id}: {_coac_name(fn)}: {op} raised "
                                  f"{exception_text(exc)}") from exc
            if not isinstance(item, Wait):
                proc.close()
                raise PluginError(f"robot {self.robot_id}: {_coac_name(fn)}: {op} yielded {_shown(item)}, not a "
                                  f"rain_twin.sim.contiki.Wait (a process yields Wait(seconds) for the time it "
                                  f"takes, and `yield from` bus transfers)")
            yield item

    def _coac_call(self, op: str, *args: Any) -> Any:
        """``INVOKE(rec, icoac, op(args))``: what a plug-in COAC raises (any exception but Ctrl-C's)
        is a :class:`~rain_twin.core.errors.PluginError` naming its class and file (the run stops
        with its log finished, apps/run.py); a built-in's is a bug, raised as it is."""
        fn = getattr(self.rec, op)
        try:
            return fn(*args)
        except KeyboardInterrupt:
            raise
        except BaseException as exc:
            if not _is_plugin(fn):
                raise
            raise PluginError(f"robot {self.robot_id}: {_coac_name(fn)}: {op} raised {exception_text(exc)}") from exc

    def blind(self, now: float) -> bool:
        """The watchdog's test: either of its stages is due (:meth:`blind_command`)."""
        return self.blind_command(now) is not None

    def blind_command(self, now: float) -> State | None:
        """What the watchdog sends now, if anything: HALT once the last own status is older than
        ``fix_timeout_s`` (or none came since the start) and the motors were last told to move;
        before that, HOLD once it is older than ``blind_hold_s``, they were told to drive and
        ``blind_guard`` (if any) finds another robot's disc on the blind drive's path. A robot with no
        own status since the start has no pose to draw that path from, and holds unasked (a plug-in
        COAC that sets its own robot recognised before any own status can drive so)."""
        if self.last_command not in MOTION_STATES or not (self.fix_timeout_s or self.blind_hold_s):
            return None
        age = math.inf if self.last_own_t is None else now - self.last_own_t
        if self.fix_timeout_s and age > self.fix_timeout_s:
            return State.HALT
        if self.blind_hold_s and age > self.blind_hold_s and self.last_command != State.HOLD and \
                (self.blind_guard is None or self.last_own_t is None
                 or self.blind_guard(self.last_command, age + BLIND_LOOKAHEAD_S)):
            return State.HOLD
        return None

    def on_timer(self) -> Process[None]:
        """The etimer event (DEVIATION, ``fix_timeout_s``, ``blind_hold_s``): HOLD, then HALT, the
        motors of a robot whose own fixes stopped; the test is repeated here, on the TMote's clock,
        as the process runs."""
        command = None if self.clock is None else self.blind_command(self.clock())
        if command is None:
            return
        u = yield from self.rec1.commandToMotor(int(command))
        self.last_command = int(command)
        self.last_u = u
        if command == State.HALT:
            self.counters.blind_halts += 1
            hooks = self.on_blind_halt
        else:
            self.counters.blind_holds += 1
            hooks = self.on_blind_hold
        for hook in hooks:
            hook(u)


def _is_plugin(fn: Callable[..., Any]) -> bool:
    """Whether a bound operation belongs to a plug-in: a class defined outside rain_twin."""
    module = getattr(type(getattr(fn, "__self__", fn)), "__module__", "") or ""
    return not (module == "rain_twin" or module.startswith("rain_twin."))


def _coac_name(fn: Callable[..., Any]) -> str:
    """``class Name (file)`` of the component a bound operation belongs to, for a message."""
    cls = type(getattr(fn, "__self__", fn))
    try:
        where = inspect.getsourcefile(cls) or inspect.getfile(cls)
    except (TypeError, OSError):
        where = cls.__module__
    return f"COAC class {cls.__qualname__} ({where})"
