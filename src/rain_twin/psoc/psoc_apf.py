"""PSoC_APF: the artificial potential field and the five IR sensors (listing A.2.2, "APFcomponent").

A port of the C of appendix A.2.2 (and §4.1.3): a PWM8 interrupt every 67 ms reads
*one* IR sensor through the analog mux and the 11-bit delta-sigma ADC, converts it to
centimetres with the sensor fit, and (one round late, exactly as the C's ``switch``)
refreshes that sensor's byte in the I2C ``outBuffer``; the main loop, on every
10-byte localisation written by the TMote, runs ``CalcoloForzaAttrattiva``,
``CalcoloForzaRepulsiva`` and ``CalcoloForzaTotale`` and leaves the state in
``outBuffer[COMMAND]``; the TMote then reads the six bytes S1..S5, STATE.

All geometry is in the firmware frame (:mod:`rain_twin.core.units`): X right, Y down,
theta in degrees clockwise seen from above. Sensor S_i faces ``theta + SENSOR_FACING_DEG[i]``
in that frame (S1 +90 ... S5 -90) and repels along ``theta + REPULSION_DIRECTION[i]``.

The program sees only its registers: an :class:`AdcMux` (``AMUX8_InputSelect`` plus
the sensor power pins, and ``DELSIG11``'s last conversion) and the I2C bytes
(:meth:`PsocApf.on_write`, :meth:`PsocApf.on_read`). Byte layouts come from
:mod:`rain_twin.core.protocol`. Constants the thesis does not print (``MIN_ATTRACTION``,
``K1..K5``, ``Ir_Bytescale``) are chosen here; docs/design/firmware.md (PSoC_APF) gives the
reasons and every deviation from the C.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from rain_twin.core.protocol import ApfReply, ApfRequest, ProtocolError, State

# --- timing (§4.1.3: "Il valore del periodo ... è stato scelto pari a 67ms") ----------
PWM_PERIOD_S = 0.067            # one sensor per PWM_interrupt, so each sensor every 0.335 s
N_SENSORS = 5                   # S1..S5 = indices 0..4 (the C's dist_exp[] / outBuffer[] index)

# outBuffer layout (the C's S1..S5 and COMMAND macros of infrarossi.h / gradient.h)
S1, S2, S3, S4, S5 = range(N_SENSORS)
COMMAND = 5
OUTBUFFER_SIZE = 6
INBUFFER_SIZE = 10

# --- ADC and the sensor fit (A.2.2 #defines) ------------------------------------------
ADC_MIN = -1024                 # DELSIG11: 11-bit signed result
ADC_MAX = 1023
VREF = 2.5                      # "riferimento ADC"
IR_FIT_A = 7426.0               # dist = a*exp(h*V) + c*exp(d*V)  [cm, V]
IR_FIT_H = -8.692
IR_FIT_C = 48.43
IR_FIT_D = -0.6997

# --- Ir_Bytescale (chosen; §4.1.3: obstacles evaluated below 50 cm, 256 levels) -------
IR_RANGE_CM = 50.0              # 0..50 cm onto 0..255
IR_BYTE_MAX = 255               # also "nothing within range"
# The switch writes S_i's byte from S_i's reading of the previous round (PWM_interrupt), and main()
# zeroes dist_exp: until sensor S5's byte has been written from its first reading -- interrupt
# 2 * 5 - 1, about 0.6 s at 67 ms -- some bytes hold the set-up's 255 or a 0 (from dist_exp's zero)
# that no sensor measured. IR_BYTES_MEASURED_AFTER counts those interrupts.
IR_BYTES_MEASURED_AFTER = 2 * N_SENSORS - 1

# AMUX8 input and sensor VCC pin of each sensor, as the C's switch selects them
# (documentation only: AdcMux.select(i) stands for both writes).
SENSOR_ADC_PORT = (0x04, 0x02, 0x00, 0x06, 0x05)          # Port_0_x
SENSOR_VCC_PIN = ("P2_2", "P2_4", "P2_6", "P2_0", "P1_6")

# --- geometry of the five sensors (A.2.2 CalcoloForzaRepulsiva) -----------------------
SENSOR_FACING_DEG = (90.0, 45.0, 0.0, -45.0, -90.0)       # S1..S5 relative to theta
MINUS_HALF_PI = -math.pi / 2
MINUS_3_4_PI = -3 * math.pi / 4
MINUS_PI = -math.pi
PLUS_3_4_PI = 3 * math.pi / 4
HALF_PI = math.pi / 2
REPULSION_DIRECTION = (MINUS_HALF_PI, MINUS_3_4_PI, MINUS_PI, PLUS_3_4_PI, HALF_PI)

# --- the APF's chosen gains (docs/design/firmware.md, "constants") --------------------
# Attraction is goal - position in cm, raised to MIN_ATTRACTION when shorter. 100 cm is
# about half the arena diagonal (242 cm): |F_att| then spans only 100..242 over the
# floor, so the distance at which an obstacle bends the course changes little with the
# distance to the goal, and the constant IR baseline (K_i/255 with nothing in range)
# never outweighs the goal.
MIN_ATTRACTION = 100.0
# K_i / byte: with nothing in range each sensor still pushes K_i/255 (~20), a baseline
# of about -47 along the heading that MIN_ATTRACTION must outweigh. K3 = 5000 makes an
# obstacle at 15 cm (byte 76) on S2 or S3 take the robot out of STRAIGHT against
# |F_att| = 100. K grows 5 % per sensor from S1 to S5 because S5 (-90 deg in the
# firmware frame) is the side of the reserved disc (docs/design/plant.md, "Handedness"): obstacles there
# push harder (S4/S5 react from 20 cm, S1/S2 from 15 cm) and a frontal obstacle turns
# the robot away from the disc side (ROLL2). 10 % per sensor tilted the free-space
# force by 12 deg of STRAIGHT's 30 deg band; 5 % tilts it 6 deg.
K1 = 4500.0
K2 = 4750.0
K3 = 5000.0
K4 = 5250.0
K5 = 5500.0
K_DEFAULT = (K1, K2, K3, K4, K5)


class AdcMux(Protocol):
    """The PSoC_APF's analog front end as the program sees it.

    ``select(i)`` is ``PRT2DR = 0; AMUX8_InputSelect(port); PRT2DR |= vcc``: sensor
    ``i`` (0..4 = S1..S5) alone is powered and routed to the ADC. ``read()`` is
    ``acquisi``, the last DELSIG11 conversion of the selected sensor, -1024..1023.
    """

    def select(self, channel: int) -> None: ...

    def read(self) -> int: ...


@dataclass
class Force:
    """The C's ``struct FORCE { int x; int y; }``: integer components (16-bit on the M8C)."""

    x: int = 0
    y: int = 0


@dataclass(frozen=True)
class ApfDecision:
    """What one localisation computed, for logging: forces (firmware frame, cm-ish units),
    the total force angle and heading (rad), the two products and the state."""

    attraction: tuple[int, int]
    repulsion: tuple[int, int]
    total: tuple[int, int]
    angle: float
    theta: float
    pVett: float
    pScal: float
    state: State
    ir: tuple[int, int, int, int, int]


def _int16(value: float) -> int:
    """Store into a C ``int`` of the M8C: truncate toward zero, wrap to 16 bits."""
    v = int(value)
    return ((v + 0x8000) & 0xFFFF) - 0x8000


def adc_to_volts(acquisi: int) -> float:
    """``tmp = (((float)acquisi)/1024)*Vref + Vref``: ADC code -> sensor volts (0..5 V)."""
    return (float(acquisi) / 1024) * VREF + VREF


def ir_distance_cm(volts: float) -> float:
    """The sensor fit of A.2.2: ``a*exp(h*V) + c*exp(d*V)`` in cm."""
    return IR_FIT_A * math.exp(IR_FIT_H * volts) + IR_FIT_C * math.exp(IR_FIT_D * volts)


def Ir_Bytescale(dist_cm: float) -> float:  # noqa: N802 - the C's name
    """The C's ``Ir_Bytescale`` (body not printed; chosen): 0..50 cm onto 0..255, unsaturated.

    The caller saturates, as the C's switch does (``if (tmp>255) ... = 255``).
    """
    return dist_cm * IR_BYTE_MAX / IR_RANGE_CM


def ir_byte(dist_cm: float) -> int:
    """The byte the switch stores: ``255`` if ``Ir_Bytescale > 255``, else ``(BYTE)tmp`` (truncated)."""
    tmp = Ir_Bytescale(dist_cm)
    if tmp > IR_BYTE_MAX:
        return IR_BYTE_MAX
    return max(0, int(tmp))


def decide(angle: float, theta: float) -> tuple[State, float, float]:
    """The wheel policy of ``CalcoloForzaTotale``: force angle and heading (rad) -> state.

    ``pVett = sin(theta - angle)``, ``pScal = cos(theta - angle)`` written as the C does.
    """
    pVett = (math.cos(angle) * math.sin(theta)) - (math.sin(angle) * math.cos(theta))
    pScal = (math.cos(angle) * math.cos(theta)) + (math.sin(angle) * math.sin(theta))
    if -0.5 <= pVett <= 0.5 and pScal > 0:
        state = State.STRAIGHT
    elif (pVett < -0.5 and pScal > 0) or (pVett < 0 and pScal <= 0):
        state = State.ROLL2
    else:
        state = State.HOLD
    return state, pVett, pScal


class PsocApf:
    """The PSoC_APF program: IR round robin in :meth:`PWM_interrupt`, the APF on I2C writes.

    ``adc_mux`` is the analog front end (:class:`AdcMux`). ``k`` (K1..K5) and
    ``min_attraction`` default to the chosen module constants. Construction is the C's
    ``main()`` set-up: ``outBuffer`` all 255, ``dist_exp`` all 0, S1 selected.
    """

    def __init__(self, adc_mux: AdcMux, k: tuple[float, ...] = K_DEFAULT,
                 min_attraction: float = MIN_ATTRACTION) -> None:
        if len(k) != N_SENSORS:
            raise ValueError(f"K1..K5: {N_SENSORS} gains expected, got {len(k)}")
        self._adc = adc_mux
        self.k = tuple(float(x) for x in k)
        self.min_attraction = float(min_attraction)
        self.outBuffer = bytearray([IR_BYTE_MAX] * OUTBUFFER_SIZE)
        # inBuffer as main() initialises it (Xgoal high byte 200); replaced by each request.
        self.inBuffer = bytearray([0, 0, 0, 0, 0, 0, 200, 0, 0, 0])
        self.acquisi = 0
        self.dist_exp = [0.0] * N_SENSORS
        self.mux = 0
        self.interrupts = 0        # PWM_interrupt calls so far (bookkeeping, not the C's)
        self.ForzaAttrattiva = Force()
        self.ForzaRepulsiva = Force()
        self.rejected = 0          # I2C writes that are not a 10-byte ApfRequest
        self.requests = 0          # accepted localisations
        self.last: ApfDecision | None = None
        # "Comincio ad acquisire dal sensore S1"
        self._adc.select(S1)

    # --- PWM8 interrupt: one sensor per call -------------------------------------------
    def PWM_interrupt(self) -> None:  # noqa: N802
        """Read the selected sensor into ``dist_exp[mux]``, refresh the *next* sensor's byte, switch.

        The C's ``switch(mux)``: case m writes ``outBuffer[m+1]`` from ``dist_exp[m+1]``
        -- that sensor's reading of the previous round, 4 interrupts old -- then selects
        sensor m+1 (case 4 wraps to S1). So the bytes refresh in the order S2, S3, S4,
        S5, S1, each once per 5 interrupts, and a reading reaches the I2C buffer 4
        interrupts (268 ms) after it was taken.
        """
        self.acquisi = int(self._adc.read())
        tmp = adc_to_volts(self.acquisi)
        self.dist_exp[self.mux] = ir_distance_cm(tmp)
        nxt = (self.mux + 1) % N_SENSORS
        self.outBuffer[nxt] = ir_byte(self.dist_exp[nxt])
        self._adc.select(nxt)           # PRT2DR = 0x00; AMUX8_InputSelect(..); VCC on
        self.mux = nxt
        self.interrupts += 1

    @property
    def ir_measured(self) -> bool:
        """Whether every byte S1..S5 of ``outBuffer`` now comes from a reading of its sensor
        (after the first round robin's one-round-late writes, :data:`IR_BYTES_MEASURED_AFTER`)."""
        return self.interrupts >= IR_BYTES_MEASURED_AFTER

    # --- I2C slave face ----------------------------------------------------------------
    def on_write(self, frame: object) -> None:     # anything a bus may deliver: non-bytes are counted
        """I2CHW_WR_COMPLETE: a localisation (ApfRequest, 10 bytes) -> run the APF.

        A write that does not decode is counted in ``rejected`` and ignored (the C would
        compute on a half-overwritten ``inBuffer``; a listed deviation). Never raises.
        """
        if not isinstance(frame, (bytes, bytearray, memoryview)):
            self.rejected += 1
            return
        try:
            ApfRequest.decode(frame)    # type: ignore[arg-type]  # it reads any buffer
        except ProtocolError:
            self.rejected += 1
            return
        self.inBuffer[:] = bytes(frame)
        self.requests += 1
        self.CalcoloForzaAttrattiva()
        self.CalcoloForzaRepulsiva()
        self.CalcoloForzaTotale()

    def on_read(self, n: int = OUTBUFFER_SIZE) -> bytes:
        """I2CHW_InitRamRead(outBuffer): S1..S5, STATE (ApfReply layout); 0xFF past the end."""
        reply = ApfReply(tuple(self.outBuffer[:N_SENSORS]), self.outBuffer[COMMAND]).encode()  # type: ignore[arg-type]
        n = max(0, int(n))
        return reply[:n] + b"\xff" * max(0, n - len(reply))

    # --- the APF (second file of A.2.2) ------------------------------------------------
    def _word(self, hi: int) -> int:
        """``((int)inBuffer[hi])*256 + inBuffer[hi+1]`` in the M8C's 16-bit int."""
        return _int16(self.inBuffer[hi] * 256 + self.inBuffer[hi + 1])

    def _theta_rad(self) -> float:
        return float(self._word(4)) * math.pi / 180.0

    def CalcoloForzaAttrattiva(self) -> None:  # noqa: N802
        """F_att = goal - vehicle (int); raised to MIN_ATTRACTION when shorter (int-truncated)."""
        fa = self.ForzaAttrattiva
        fa.x = _int16(self._word(6) - self._word(0))
        fa.y = _int16(self._word(8) - self._word(2))
        norma = math.hypot(fa.x, fa.y)                    # Norma2
        if norma < self.min_attraction:
            if norma == 0.0:
                # Deviation: the C divides 0/0 here; the twin keeps (0, 0).
                return
            fa.x = _int16(self.min_attraction * fa.x / norma)
            fa.y = _int16(self.min_attraction * fa.y / norma)

    def CalcoloForzaRepulsiva(self) -> None:  # noqa: N802
        """Sum over S1..S5 of ``K_i/outBuffer[S_i]`` along ``theta + REPULSION_DIRECTION[i]``.

        Each ``ForzaRepulsiva.x += intensity*cos(direction)`` stores into an ``int``, so
        the running sum is truncated toward zero after every sensor, as in the C.
        A byte of 0 (only the power-on ``dist_exp = 0`` gives one) divides by 1 instead
        (deviation: the C divides by zero).
        """
        angle = self._theta_rad()
        fr = self.ForzaRepulsiva
        for i in range(N_SENSORS):
            direction = REPULSION_DIRECTION[i] + angle
            intensity = self.k[i] / max(1, self.outBuffer[i])
            if i == S1:
                fr.x = _int16(intensity * math.cos(direction))
                fr.y = _int16(intensity * math.sin(direction))
            else:
                fr.x = _int16(fr.x + intensity * math.cos(direction))
                fr.y = _int16(fr.y + intensity * math.sin(direction))

    def CalcoloForzaTotale(self) -> None:  # noqa: N802
        """Total = repulsion + attraction (into ``ForzaRepulsiva``, as the C), angle, state."""
        fr, fa = self.ForzaRepulsiva, self.ForzaAttrattiva
        repulsion = (fr.x, fr.y)
        fr.x = _int16(fr.x + fa.x)
        fr.y = _int16(fr.y + fa.y)
        angle = math.atan2(float(fr.y), float(fr.x))
        theta = self._theta_rad()
        state, pVett, pScal = decide(angle, theta)
        self.outBuffer[COMMAND] = int(state)
        self.last = ApfDecision((fa.x, fa.y), repulsion, (fr.x, fr.y), angle, theta, pVett, pScal,
                                state, tuple(self.outBuffer[:N_SENSORS]))  # type: ignore[arg-type]

    @property
    def state(self) -> int:
        """``outBuffer[COMMAND]``: 255 until the first localisation, then a :class:`State`."""
        return self.outBuffer[COMMAND]
