"""Every byte format of RAiN2, written once: the twin's ``i2ccom.h``.

The thesis puts the shared constants of the TMote and the three PSoCs in a header
(``i2ccom.h``) that the appendix does not print; the frame layouts are in §4.1.3
(Fig. 4.9-4.13) and in the C of appendix A. Each message has one encoder and one
decoder here; the firmware (both sides of the I2C bus), the visual server and the
logger all use these and nothing else.

Layouts (2-byte fields are unsigned, high byte first, as ``add_to_buff`` makes them):

* localisation datagram, UDP port 1010, 12 bytes (A.1.3, Fig. 4.9):
  ``ID MT SX SY OR CX CY`` -- positions in (floor-plane) pixels, OR in degrees.
* PSoC_APF request, 10 bytes, *no* start/stop bytes (A.1.1 ``CAC_start``):
  ``SX SY THETA GX GY`` in cm and degrees (Fig. 4.10).
* PSoC_APF reply, 6 bytes: ``S1 S2 S3 S4 S5 STATE`` (Fig. 4.12).
* PSoC_GRP STATUS: ``0x7D TYPE SX SY OR CX CY N (CXi CYi)*N 0x7E``, pixels (Fig. 4.11).
* PSoC_GRP FINAL_STATUS: ``0x7D TYPE SX SY OR CX CY 0x7E`` (the datagram minus ID).
* PSoC_GRP reply, 1 byte: the state.
* PSoC_MOTOR: ``0x7D TYPE [DXV SXV] 0x7E``; REMOTE carries the two speed bytes
  (Fig. 4.13), STOP and GO none.

Values the header held but the thesis does not print (message types, state codes,
I2C addresses) are chosen here; docs/design/firmware.md lists them.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

# --- framing (§4.1.3: "Per il byte di start è stato scelto il valore 0x7D e come
# byte di stop 0x7E") -------------------------------------------------------------
I2C_START_BYTE = 0x7D
I2C_STOP_BYTE = 0x7E

UDP_PORT = 1010          # pisa.c: uip_udp_bind(c, HTONS(1010))
# The visual server's address as the robots' uIP sees it (pisa.c prints it for every datagram).
# The thesis does not give it; 172.16.0.1 is the radio-side address of Contiki 2.0's sky
# gateway (platform/sky/gateway.c), whose 172.16/16 network the robots' client configuration
# uses. Any other address prints at most 5 characters more (0.4 ms at 115200 baud).
SERVER_IP = (172, 16, 0, 1)
DATAGRAM_LEN = 12        # ID(1) MT(1) SX(2) SY(2) OR(2) CX(2) CY(2)
MAX_ROBOTS = 8           # bit masks of one byte (CAC_initParam: numRobot < 9)
APF_REQUEST_LEN = 10
APF_REPLY_LEN = 6
GRP_REPLY_LEN = 1
GRP_MAX_NEIGHBOURS = 2   # PSoC_GRP reads at most C2 and C3 (A.2.1)
I2C_BUFFER_LENGTH = 32   # PSoC_MOTOR abBuffer[32]; the GRP buffer is sized alike


class MsgType(enum.IntEnum):
    """``I2C_MSG_TYPE_*``: the TM/MT byte of datagrams and I2C frames (values chosen)."""

    STATUS = 0x01
    FINAL_STATUS = 0x02
    STOP = 0x10
    GO = 0x11
    REMOTE = 0x12


class State(enum.IntEnum):
    """The hybrid automaton's states and the COAC commands (values chosen)."""

    STRAIGHT = 0x01
    HOLD = 0x02
    ROLL = 0x03
    ROLL2 = 0x04
    GOAL_REACHED = 0x05
    HALT = 0x06


class I2CAddress(enum.IntEnum):
    """7-bit slave addresses; on the wire ``addr << 1 | R/W`` (the C's ``*_ADDR_WRITE/READ``)."""

    GRP = 0x10    # CAC_COMP_ADDR_*  (PSoC_GRP)
    APF = 0x11    # OAC_COMP_ADDR_*  (PSoC_APF)
    MOTOR = 0x12  # MOTOR_COMP_ADDR_* (PSoC_MOTOR)


def addr_write(addr: int) -> int:
    """The address byte of a write transfer (R/W bit 0)."""
    return (addr << 1) & 0xFE


def addr_read(addr: int) -> int:
    """The address byte of a read transfer (R/W bit 1)."""
    return ((addr << 1) | 1) & 0xFF


class ProtocolError(ValueError):
    """A frame or datagram that does not match its layout; the message says how."""


def _u16(name: str, value: int) -> bytes:
    value = int(value)
    if not 0 <= value <= 0xFFFF:
        raise ProtocolError(f"{name}={value} does not fit an unsigned 16-bit field")
    return bytes((value >> 8, value & 0xFF))


def _u8(name: str, value: int) -> int:
    value = int(value)
    if not 0 <= value <= 0xFF:
        raise ProtocolError(f"{name}={value} does not fit one byte")
    return value


def _get16(buf: bytes, i: int) -> int:
    return (buf[i] << 8) | buf[i + 1]


def _check_len(what: str, buf: bytes, expected: int) -> bytes:
    buf = bytes(buf)
    if len(buf) != expected:
        raise ProtocolError(f"{what}: expected {expected} bytes, got {len(buf)}")
    return buf


def _check_frame(what: str, buf: bytes, min_len: int) -> bytes:
    buf = bytes(buf)
    if len(buf) < min_len:
        raise ProtocolError(f"{what}: frame of {len(buf)} bytes, at least {min_len} expected")
    if buf[0] != I2C_START_BYTE:
        raise ProtocolError(f"{what}: first byte 0x{buf[0]:02x} is not the start byte 0x7d")
    if buf[-1] != I2C_STOP_BYTE:
        raise ProtocolError(f"{what}: last byte 0x{buf[-1]:02x} is not the stop byte 0x7e")
    return buf


# --- localisation datagram (A.1.3) ----------------------------------------------------
@dataclass(frozen=True)
class Localization:
    """One 12-byte datagram of the visual server: a status or, for one robot, its goal."""

    robot_id: int
    mt: MsgType
    sx: int
    sy: int
    orientation: int  # degrees, 0..359, in the firmware (image) frame
    cx: int
    cy: int

    def encode(self) -> bytes:
        if not 1 <= self.robot_id <= MAX_ROBOTS:
            raise ProtocolError(f"robot id {self.robot_id} outside 1..{MAX_ROBOTS}")
        return (
            bytes((self.robot_id, _u8("MT", self.mt)))
            + _u16("SX", self.sx) + _u16("SY", self.sy) + _u16("OR", self.orientation)
            + _u16("CX", self.cx) + _u16("CY", self.cy)
        )

    @classmethod
    def from_px_pose(cls, robot_id: int, sx: float, sy: float, heading_deg: float,
                     mt: MsgType = MsgType.STATUS) -> "Localization":
        """The datagram for a pose in floor pixels with a firmware heading in degrees.

        The reserved-disc centre is computed in the firmware frame (docs/design/plant.md); every
        field is rounded half up and clamped into 0..65535 (a disc centre off the image
        edge would wrap in the C's unsigned short). The one place a pose becomes a datagram.
        """
        from rain_twin.core import units

        def field(v: float) -> int:
            return min(max(math.floor(v + 0.5), 0), 0xFFFF)

        cu, cv = units.reserved_disc_centre(sx, sy, math.radians(heading_deg), units.R_C_CM * units.PX_PER_CM)
        return cls(robot_id, mt, field(sx), field(sy), math.floor(heading_deg + 0.5) % 360, field(cu), field(cv))

    @classmethod
    def from_world_pose(cls, robot_id: int, x_m: float, y_m: float, theta_rad: float,
                        mt: MsgType = MsgType.STATUS) -> "Localization":
        """The datagram the visual server sends for a robot at a world pose (m, rad CCW)."""
        from rain_twin.core import units

        u, v = units.world_to_px(x_m, y_m)
        return cls.from_px_pose(robot_id, u, v, units.heading_world_to_fw_deg(theta_rad), mt)

    @classmethod
    def decode(cls, buf: bytes) -> "Localization":
        buf = _check_len("localisation datagram", buf, DATAGRAM_LEN)
        if not 1 <= buf[0] <= MAX_ROBOTS:
            raise ProtocolError(f"localisation datagram: robot id {buf[0]} outside 1..{MAX_ROBOTS}")
        if buf[1] not in (MsgType.STATUS, MsgType.FINAL_STATUS):
            raise ProtocolError(f"localisation datagram: unknown MT 0x{buf[1]:02x}")
        return cls(buf[0], MsgType(buf[1]), _get16(buf, 2), _get16(buf, 4), _get16(buf, 6),
                   _get16(buf, 8), _get16(buf, 10))


# --- PSoC_APF (A.2.2) -------------------------------------------------------------
@dataclass(frozen=True)
class ApfRequest:
    """The 10 bytes ``CAC_start`` sends to PSoC_APF: pose and goal in cm, theta in degrees."""

    sx: int
    sy: int
    theta: int
    gx: int
    gy: int

    def encode(self) -> bytes:
        return (_u16("SX", self.sx) + _u16("SY", self.sy) + _u16("THETA", self.theta)
                + _u16("GX", self.gx) + _u16("GY", self.gy))

    @classmethod
    def decode(cls, buf: bytes) -> "ApfRequest":
        buf = _check_len("APF request", buf, APF_REQUEST_LEN)
        return cls(*(_get16(buf, i) for i in range(0, 10, 2)))


@dataclass(frozen=True)
class ApfReply:
    """PSoC_APF's 6-byte answer: the five IR bytes S1..S5 (255 = nothing in range), the state."""

    ir: tuple[int, int, int, int, int]
    state: int

    def encode(self) -> bytes:
        if len(self.ir) != 5:
            raise ProtocolError(f"APF reply: 5 IR bytes expected, got {len(self.ir)}")
        return bytes([_u8(f"S{i + 1}", b) for i, b in enumerate(self.ir)] + [_u8("state", self.state)])

    @classmethod
    def decode(cls, buf: bytes) -> "ApfReply":
        buf = _check_len("APF reply", buf, APF_REPLY_LEN)
        return cls(tuple(buf[:5]), buf[5])  # type: ignore[arg-type]


# --- PSoC_GRP (A.2.1) -------------------------------------------------------------
@dataclass(frozen=True)
class GrpStatus:
    """STATUS frame for PSoC_GRP: own pose and disc centre, then the touching neighbours' centres.

    All coordinates in pixels, as the datagram carries them (``robot_information``
    keeps the raw pixel centres; the GRP scales its radii with ``SCALING``).
    """

    sx: int
    sy: int
    theta: int
    cx: int
    cy: int
    neighbours: tuple[tuple[int, int], ...] = field(default_factory=tuple)

    def encode(self) -> bytes:
        body = bytearray((I2C_START_BYTE, MsgType.STATUS))
        body += (_u16("SX", self.sx) + _u16("SY", self.sy) + _u16("OR", self.theta)
                 + _u16("CX", self.cx) + _u16("CY", self.cy))
        body.append(_u8("N", len(self.neighbours)))
        for k, (nx, ny) in enumerate(self.neighbours):
            body += _u16(f"CX{k + 1}", nx) + _u16(f"CY{k + 1}", ny)
        body.append(I2C_STOP_BYTE)
        return bytes(body)

    @classmethod
    def decode(cls, buf: bytes) -> "GrpStatus":
        buf = _check_frame("GRP STATUS", buf, 14)
        if buf[1] != MsgType.STATUS:
            raise ProtocolError(f"GRP STATUS: type byte 0x{buf[1]:02x} is not STATUS")
        n = buf[12]
        if len(buf) != 4 * n + 14:
            raise ProtocolError(f"GRP STATUS: N={n} needs {4 * n + 14} bytes, got {len(buf)}")
        nbrs = tuple((_get16(buf, 13 + 4 * k), _get16(buf, 15 + 4 * k)) for k in range(n))
        return cls(_get16(buf, 2), _get16(buf, 4), _get16(buf, 6), _get16(buf, 8), _get16(buf, 10), nbrs)


@dataclass(frozen=True)
class GrpFinalStatus:
    """FINAL_STATUS frame: the goal pose and the goal's reserved-disc centre, in pixels."""

    sx: int
    sy: int
    theta: int
    cx: int
    cy: int

    def encode(self) -> bytes:
        return (bytes((I2C_START_BYTE, MsgType.FINAL_STATUS)) + _u16("SX", self.sx) + _u16("SY", self.sy)
                + _u16("OR", self.theta) + _u16("CX", self.cx) + _u16("CY", self.cy)
                + bytes((I2C_STOP_BYTE,)))

    @classmethod
    def decode(cls, buf: bytes) -> "GrpFinalStatus":
        buf = _check_frame("GRP FINAL_STATUS", buf, 13)
        if len(buf) != 13:
            raise ProtocolError(f"GRP FINAL_STATUS: expected 13 bytes, got {len(buf)}")
        if buf[1] != MsgType.FINAL_STATUS:
            raise ProtocolError(f"GRP FINAL_STATUS: type byte 0x{buf[1]:02x} is not FINAL_STATUS")
        return cls(_get16(buf, 2), _get16(buf, 4), _get16(buf, 6), _get16(buf, 8), _get16(buf, 10))


# --- PSoC_MOTOR (A.2.3, A.1.2) --------------------------------------------------------
@dataclass(frozen=True)
class MotorCommand:
    """A frame for PSoC_MOTOR: STOP, GO, or REMOTE with the right (DXV) and left (SXV) bytes.

    The speed reference the PSoC follows is ``byte * 10`` encoder ticks per 100 ms.
    """

    mt: int
    dxv: int = 0
    sxv: int = 0

    def encode(self) -> bytes:
        if self.mt == MsgType.REMOTE:
            return bytes((I2C_START_BYTE, MsgType.REMOTE, _u8("DXV", self.dxv), _u8("SXV", self.sxv),
                          I2C_STOP_BYTE))
        return bytes((I2C_START_BYTE, _u8("TYPE", self.mt), I2C_STOP_BYTE))

    @classmethod
    def decode(cls, buf: bytes) -> "MotorCommand":
        """Decode a frame; an unknown type decodes (PSoC_MOTOR brakes on it) rather than raising."""
        buf = _check_frame("motor frame", buf, 3)
        if buf[1] == MsgType.REMOTE:
            if len(buf) != 5:
                raise ProtocolError(f"motor REMOTE: expected 5 bytes, got {len(buf)}")
            return cls(MsgType.REMOTE, buf[2], buf[3])
        return cls(buf[1])
