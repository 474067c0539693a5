"""The Motor Component stub on the TMote (listing A.1.2, ``motor.c``).

``commandToMotor(command)`` turns a state into the two wheel speed bytes and writes one
REMOTE frame to PSoC_MOTOR: ``0x7D REMOTE DXV SXV 0x7E`` (Fig. 4.13). DX is the right
wheel, SX the left; the PSoC follows ``byte * 10`` encoder ticks per 100 ms. The stub
never sends GO or STOP: a non-zero REMOTE starts the PSoC's loop, a 0/0 one stops it.

The wheel table (A.1.2):

=============  ==============  ===============
state          DX (right)      SX (left)
=============  ==============  ===============
STRAIGHT       V_STRAIGHT      V_STRAIGHT
HOLD           V_HOLD          0
ROLL           V_STRAIGHT/3    2*V_STRAIGHT/3
ROLL2          0               V_HOLD
other          0               0
=============  ==============  ===============

In the world HOLD pivots on the stopped left wheel (a left turn, toward the reserved
disc, which is on the robot's physical left: units.py) and ROLL2 on the right one.
Constants and the HOLD drift are in docs/design/firmware.md, the TMote side.

The operation is a process (:mod:`rain_twin.sim.contiki`):
``u = yield from rec1.commandToMotor(command)``; it returns the C's ``u[]`` as
``(DX, SX)``.

:class:`RemoteMotorStub` is remote mode's stub (the live view's Teleop, engine/control.py):
the same REMOTE frame, with speed bytes set by hand instead of the wheel table's.
"""

from __future__ import annotations

from rain_twin.core import units
from rain_twin.core.protocol import I2CAddress, MotorCommand, MsgType, State
from rain_twin.sim.contiki import Process
from rain_twin.tmote.crtk import Component, Interface, Runtime

# ``DECLARE_INTERFACE(imotor, { void (* commandToMotor) (int8 command, float u[]); })``
IMOTOR = Interface("imotor", ("commandToMotor",))

# --- chosen speed bytes (i2ccom.h is not printed) -------------------------------------
# 80 * 10 = 800 ticks per 100 ms = 0.298 m/s: the 0.3 m/s of §6.1 ("805 tacche a colpo").
V_STRAIGHT = 80
# HOLD drives the right wheel alone. 60 -> 600 ticks/100 ms = 0.224 m/s at the rim, a yaw
# rate of 0.224 / 0.115 m = 1.94 rad/s: the theory's hold rate v/R_C = 0.3/0.15 = 2 rad/s,
# the rate PSoC_GRP's thresholds are tuned for (0.2 rad per 10 Hz localisation).
V_HOLD = 60
STOP_WHEEL = 0

WHEEL_TABLE: dict[int, tuple[int, int]] = {
    State.STRAIGHT: (V_STRAIGHT, V_STRAIGHT),
    State.HOLD: (V_HOLD, STOP_WHEEL),
    State.ROLL: (V_STRAIGHT // 3, 2 * V_STRAIGHT // 3),   # C integer division: 26, 53
    State.ROLL2: (STOP_WHEEL, V_HOLD),
}


# --- the opt-in "grp_radii" table (DEVIATION, docs/design/firmware.md, the TMote side) ----------
# The wheel track the stub assumes: models/rain2.xml has the wheels at +-5.75 cm.
TRACK_CM = 11.5


def inner_wheel_byte(outer: int, radius_cm: float, track_cm: float = TRACK_CM) -> int:
    """Speed byte of the inner wheel for a turn of ``radius_cm`` (robot centre) with the outer at ``outer``.

    A differential drive turning on radius R has wheel speeds in the ratio
    ``(R - b/2) / (R + b/2)``; rounded to a whole byte.
    """
    half = track_cm / 2
    return round(outer * (radius_cm - half) / (radius_cm + half))


V_ROLL_OUTER = 2 * V_STRAIGHT // 3                                          # 53, the thesis's ROLL SX
V_HOLD_INNER = inner_wheel_byte(V_HOLD, units.R_C_CM)                       # 27: R = 15.2 cm
V_ROLL_INNER = inner_wheel_byte(V_ROLL_OUTER, units.R_C_CM + units.R_S_CM)  # 33: R = 24.7 cm

GRP_RADII_TABLE: dict[int, tuple[int, int]] = {
    State.STRAIGHT: (V_STRAIGHT, V_STRAIGHT),
    State.HOLD: (V_HOLD, V_HOLD_INNER),        # left turn on R_C around the disc centre
    State.ROLL: (V_ROLL_INNER, V_ROLL_OUTER),  # right turn on R_C + R_s
    State.ROLL2: (V_HOLD_INNER, V_HOLD),       # right turn on R_C
}

WHEEL_TABLES: dict[str, dict[int, tuple[int, int]]] = {"thesis": WHEEL_TABLE, "grp_radii": GRP_RADII_TABLE}


def wheel_bytes(command: int, table: dict[int, tuple[int, int]] = WHEEL_TABLE) -> tuple[int, int]:
    """(DXV, SXV) for a state; GOAL_REACHED, HALT and anything unknown stop both wheels."""
    return table.get(int(command), (STOP_WHEEL, STOP_WHEEL))


class MotorStub(Component):
    """``IMPLEMENT_COMPONENT(motor, {commandToMotor})``: the REMOTE writer on the I2C bus.

    ``bus`` is the TMote's I2C master (``write(addr7, data)`` process). ``table`` names the
    wheel table (:data:`WHEEL_TABLES`): ``"thesis"`` (A.1.2) or ``"grp_radii"`` (a listed
    deviation). ``u`` is the C's ``u[]`` as the stub last wrote it; ``last_frame``/``last_acked``
    what went on the bus.
    """

    provides = (IMOTOR,)

    def __init__(self, bus, addr: int = I2CAddress.MOTOR, table: str = "thesis") -> None:
        if table not in WHEEL_TABLES:
            raise ValueError(f"wheel table {table!r}: expected one of {', '.join(WHEEL_TABLES)}")
        self.bus = bus
        self.addr = int(addr)
        self.table_name = table
        self.table = WHEEL_TABLES[table]
        self.u: tuple[int, int] = (STOP_WHEEL, STOP_WHEEL)
        self.last_command: int | None = None
        self.last_frame: bytes = b""
        self.last_acked = True
        self.commands = 0

    def construct(self, crtk: Runtime) -> None:
        self.u = (STOP_WHEEL, STOP_WHEEL)

    def destroy(self) -> None:
        pass

    def commandToMotor(self, command: int) -> Process[tuple[int, int]]:
        """Write ``0x7D REMOTE DXV SXV 0x7E`` for ``command``; return ``(DXV, SXV)`` (the C's ``u[]``).

        DEVIATION: for ROLL2 the C writes DX = STOP_WHEEL but records ``u[0] = V_STRAIGHT``;
        the twin returns what went on the wire (``u[]`` is unused by pisa.c either way).
        The C ignores the bus's ACKs; so does the twin (a NACK is counted by the bus).
        """
        dxv, sxv = self.speed_bytes(command)
        frame = MotorCommand(MsgType.REMOTE, dxv, sxv).encode()
        self.last_acked = yield from self.bus.write(self.addr, frame)
        self.last_command = int(command)
        self.last_frame = frame
        self.commands += 1
        self.u = (dxv, sxv)
        return self.u

    def speed_bytes(self, command: int) -> tuple[int, int]:
        """The (DXV, SXV) bytes a command goes out with: A.1.2's wheel table."""
        return wheel_bytes(command, self.table)


REMOTE_COMPONENT = "motor_remote"   # the CRTK name of the hand-driven Motor stub


class RemoteMotorStub(MotorStub):
    """The Motor stub of remote mode: the same REMOTE frame on the same bus, with the speed
    bytes a person set (:meth:`set_speed_bytes`) whatever state it is asked for, so the COAC's
    cycles, which go on, write the hand's bytes instead of the wheel table's. Bound to the
    main process's ``rec1`` by a CRTK rebinding (Fig. 3.6); binding ``"motor"`` back hands
    the wheels to the COAC again."""

    def __init__(self, bus, **kwargs) -> None:
        super().__init__(bus, **kwargs)
        self.set_speed_bytes(STOP_WHEEL, STOP_WHEEL)

    def set_speed_bytes(self, dxv: int, sxv: int) -> None:
        self.hand = (int(dxv), int(sxv))

    def speed_bytes(self, command: int) -> tuple[int, int]:
        """The hand's bytes, whatever the command (the frame is MotorStub.commandToMotor's)."""
        return self.hand
