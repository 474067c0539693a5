"""PSoC_MOTOR: the PID wheel-speed loop (listing A.2.3, "Controllo motori").

A port of the C of appendix A.2.3 (and §4.1.3). ``main()`` waits for I2C writes and
switches on the type byte: STOP, GO, REMOTE (two speed bytes, ``RifVel = byte*10``
encoder ticks per 100 ms) or anything else (brake). While ``Timer_Integrazione``
runs, its interrupt every 100 ms reads the two event-based encoder counters and calls
``Integra()``: per wheel a PID on ticks per sample whose output is the PWM8 duty
(0..255) and whose sign sets the L298 direction pins.

The program sees only its registers (:class:`MotorRegisters`: encoder counters, port
pins, PWM8 pulse widths) and its timer (:class:`IntegrationTimer`). Per-wheel
variables live in :class:`WheelLoop` under the C's names without the side suffix:
``motor.DX.IntegraleErrore`` is the C's ``IntegraleErroreDX``. Gains are provisional
(module defaults ``KP``, ``KI``, ``KD``, chosen on the physics twin).
docs/design/firmware.md (PSoC_MOTOR) lists the choices and every deviation from the C. By default
the program is the C as printed, with two bugs of the C fixed (the -255 wrap and the
``PRT2DR`` typo); three opt-in deviations (``zero_reference_brake``,
``clear_counters_on_start``, ``brake_on_zero_remote``) patch what a too-weak plant once
needed, and a fourth (``reverse_output_brake``) takes the reverse drive out of the loop, so
that a direction-less encoder can never hold a wheel in a reverse runaway.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from rain_twin.core.protocol import I2C_BUFFER_LENGTH, MotorCommand, MsgType, ProtocolError
from rain_twin.core.units import PID_PERIOD_S, SPEED_BYTE_TICKS

__all__ = [
    "PID_PERIOD_S", "KP", "KI", "KD", "INTEGRAL_LIMIT", "U_MAX", "SIDES",
    "MotorRegisters", "IntegrationTimer", "WheelLoop", "PsocMotor", "pins_for",
]

# --- chosen gains (the listing prints none; docs/design/firmware.md, PSoC_APF and PSoC_MOTOR) -------------------
# Plant seen by one 100 ms sample (hardware/motor.py, docs/design/plant.md): steady ticks per sample
# 7.15 * (duty - 18.6), the dead band being the gearbox's dry friction; the mechanical time
# constant is 0.14 s, longer than the sample. Chosen on the physics twin
# (benchmarks/pid_step_response.py) for two things: a step to 800 ticks without overshoot
# (settled within 3 % in 0.8 s), and -- because the encoders carry no direction -- a wheel
# whose reference drops to 0 stopping before the integral has wound below the dead band:
# with an integral-heavy pair (0.05, 0.1) the stopping wheel's ticks wind it to full
# reverse, and a reversed wheel reads as speed, so it never comes back (HOLD spins).
KP = 0.15
KI = 0.08
KD = 0.0
# Anti-windup (§4.1.3: "saturazione software ... soprattutto per la componente
# integrale"; the listing does not print it): the integral alone may ask for at most
# full duty, either way. Steady state at cruise needs I ~= 130.
INTEGRAL_LIMIT = 255.0
ZERO_REFERENCE_BRAKE = False      # opt-in deviation (Integra): brake a zero-reference wheel
CLEAR_COUNTERS_ON_START = False   # opt-in deviation (on_write): a (re)start clears the counters
BRAKE_ON_ZERO_REMOTE = False      # opt-in deviation (on_write): REMOTE 0,0 brakes both wheels
REVERSE_OUTPUT_BRAKE = False      # opt-in deviation (Integra): a negative output brakes instead of reversing
U_MAX = 255                 # PWM8: 8-bit pulse width
ENCODER_RESET_VALUE = 2     # main(), STOP, GO: MisuraEncoderDX = 2 (kept; no effect here)

SIDES = ("DX", "SX")        # DX = right wheel (motor 1, M1A/M1B), SX = left (motor 2, M2A/M2B)


class MotorRegisters(Protocol):
    """PSoC_MOTOR's devices, per side ``"DX"`` (right) or ``"SX"`` (left).

    * ``read_encoder(side)``: edges counted by the side's DigInv interrupt since the
      last read, then cleared (``MisuraEncoder1/2``). One channel per encoder: a
      magnitude, never negative.
    * ``write_pins(side, a, b)``: the L298 inputs M1A/M1B (DX) or M2A/M2B (SX):
      (1,0) forward, (0,1) reverse, (0,0) coast, (1,1) brake.
    * ``write_pulse_width(side, duty)``: ``PWM8_DX/SX_WritePulseWidth``, 0..255.
    """

    def read_encoder(self, side: str) -> int: ...

    def write_pins(self, side: str, a: bool, b: bool) -> None: ...

    def write_pulse_width(self, side: str, duty: int) -> None: ...


class IntegrationTimer(Protocol):
    """``Timer_Integrazione``: while started it fires every PID_PERIOD_S; the world then
    calls :meth:`PsocMotor.Timer_interrupt`. ``start()`` restarts the period."""

    def start(self) -> None: ...

    def stop(self) -> None: ...


@dataclass
class WheelLoop:
    """One wheel's controller variables; field ``X`` is the C's ``X<side>`` (``IntegraleErroreDX``).

    ``u`` is left as the C leaves ``uDX``: saturated and made non-negative;
    ``u_raw`` (twin only, for logging) is the signed PID sum before that.
    """

    RifVel: int = 0
    MisuraEncoder: int = ENCODER_RESET_VALUE
    MisuraEncoderOld: int = ENCODER_RESET_VALUE
    # RifVel - MisuraEncoder, an int once Integra has run, 0.0 after a reset: ``int | float`` keeps
    # whichever it holds under mypyc too (a bare ``float`` there is a C double that refuses an int)
    Errore: int | float = 0.0
    ErroreOld: int | float = 0.0
    ProporzionaleErrore: float = 0.0
    IntegraleErrore: float = 0.0
    DerivataErrore: float = 0.0
    u: float = 0.0
    u_raw: float = 0.0
    tmp: int = 0
    pins: tuple[bool, bool] = (False, False)

    def reset_stop(self) -> None:
        """The variables STOP (and REMOTE 0,0) reset -- not Errore, ErroreOld, P, D."""
        self.MisuraEncoder = ENCODER_RESET_VALUE
        self.MisuraEncoderOld = ENCODER_RESET_VALUE
        self.tmp = 0
        self.u = 0.0
        self.IntegraleErrore = 0.0

    def reset_go(self) -> None:
        """The variables GO (and a starting REMOTE) reset: all of the controller."""
        self.reset_stop()
        self.Errore = 0.0
        self.ErroreOld = 0.0
        self.ProporzionaleErrore = 0.0
        self.DerivataErrore = 0.0


def pins_for(u: float) -> tuple[bool, bool]:
    """Direction pins as ``Integra`` leaves them: forward, coast if ``u == 0``, reverse if ``u < 0``."""
    if u == 0:
        return (False, False)
    if u < 0:
        return (False, True)
    return (True, False)


class PsocMotor:
    """The PSoC_MOTOR program: I2C commands in :meth:`on_write`, the PID in :meth:`Timer_interrupt`.

    Construction is ``main()``'s set-up: PWMs at 0, all four pins low, ``engine_on = 0``,
    ``MisuraEncoderDX = MisuraEncoderSX = 2``, ``outBuffer = 05 06 07``.
    """

    def __init__(self, regs: MotorRegisters, timer: IntegrationTimer, kp: float = KP,
                 ki: float = KI, kd: float = KD, integral_limit: float = INTEGRAL_LIMIT,
                 zero_reference_brake: bool = ZERO_REFERENCE_BRAKE,
                 clear_counters_on_start: bool = CLEAR_COUNTERS_ON_START,
                 brake_on_zero_remote: bool = BRAKE_ON_ZERO_REMOTE,
                 reverse_output_brake: bool = REVERSE_OUTPUT_BRAKE) -> None:
        self._regs = regs
        self.zero_reference_brake = bool(zero_reference_brake)   # False: exactly the C
        self.clear_counters_on_start = bool(clear_counters_on_start)   # False: exactly the C
        self.brake_on_zero_remote = bool(brake_on_zero_remote)   # False: exactly the C
        self.reverse_output_brake = bool(reverse_output_brake)   # False: exactly the C
        self._timer = timer
        self.Kp = float(kp)
        self.Ki = float(ki)
        self.Kd = float(kd)
        self.integral_limit = float(integral_limit)
        self.DX = WheelLoop()
        self.SX = WheelLoop()
        self.engine_on = 0x00
        self.timer_running = False       # mirrors what the program last told the timer
        self.abBuffer = bytearray(I2C_BUFFER_LENGTH)
        self.outBuffer = bytes((0x05, 0x06, 0x07))
        self.rejected = 0                # writes too short to carry a type byte
        self.nonconforming = 0           # writes protocol.MotorCommand rejects, acted on anyway (as the C)
        self.interrupts = 0
        for side in SIDES:
            self._regs.write_pulse_width(side, 0)
            self._write_pins(side, False, False)

    def wheel(self, side: str) -> WheelLoop:
        """``"DX"`` -> :attr:`DX`, ``"SX"`` -> :attr:`SX`."""
        return {"DX": self.DX, "SX": self.SX}[side]

    # --- Timer_Integrazione interrupt ----------------------------------------------------
    def Timer_interrupt(self) -> None:  # noqa: N802
        """Every PID_PERIOD_S while the timer runs: latch the encoder counters, then ``Integra()``.

        The ISR itself is not printed; the twin copies ``MisuraEncoder1/2`` (read-and-
        clear) into ``MisuraEncoderDX/SX`` first, so the power-on value 2 is never used.
        """
        self.interrupts += 1
        for side in SIDES:
            self.wheel(side).MisuraEncoder = int(self._regs.read_encoder(side))
        self.Integra()

    def Integra(self) -> None:  # noqa: N802
        """The PID of A.2.3 for both wheels, then pins and PWM duties."""
        for side in SIDES:
            w = self.wheel(side)
            w.Errore = w.RifVel - w.MisuraEncoder
            w.ProporzionaleErrore = self.Kp * w.Errore
            w.IntegraleErrore += self.Ki * (w.Errore + w.ErroreOld) / 2
            # Anti-windup of §4.1.3 (bound chosen). With reverse_output_brake the output
            # cannot go below 0 (a brake), so neither may its integral: a negative integral
            # would only hold the wheel braked after whatever made it read fast had gone.
            low = 0.0 if self.reverse_output_brake else -self.integral_limit
            w.IntegraleErrore = max(low, min(self.integral_limit, w.IntegraleErrore))
            w.DerivataErrore = self.Kd * (w.Errore - w.ErroreOld)
            w.ErroreOld = w.Errore
            w.MisuraEncoderOld = w.MisuraEncoder
            w.u = w.ProporzionaleErrore + w.DerivataErrore + w.IntegraleErrore
            w.u_raw = w.u
        for side in SIDES:
            w = self.wheel(side)
            if w.u > U_MAX:
                w.u = float(U_MAX)
            if w.u < -U_MAX:
                # Deviation: the C saturates only the positive side; -u > 255 would then
                # wrap in (BYTE)uDX. The twin saturates both.
                w.u = -float(U_MAX)
            if w.RifVel == 0 and self.zero_reference_brake:
                # OPT-IN DEVIATION (docs/design/firmware.md, PSoC_APF and PSoC_MOTOR): the encoders count edges
                # without a direction, so around a zero reference the loop has no sign to
                # work with: any motion reads as positive speed, u goes negative, the wheel
                # is driven backwards, reads faster, and runs away to full reverse unless
                # the gearbox's friction holds it first. This brakes it instead (pins 1,1,
                # duty 0) and clears its integral.
                w.IntegraleErrore = 0.0
                w.u = 0.0
                self._write_pins(side, True, True)
                continue
            if w.u < 0 and self.reverse_output_brake:
                # OPT-IN DEVIATION (docs/design/firmware.md, PSoC_APF and PSoC_MOTOR): the references are never
                # negative (REMOTE carries unsigned bytes), so a negative output only ever
                # means "slower". The C drives the wheel in reverse for it; with encoders
                # that count edges without a direction, a wheel that then turns backwards
                # faster than its reference (after a restart that counted a coast's edges,
                # or pushed back by another robot) reads as too much forward speed, u stays
                # negative, and both wheels lock at full reverse: 255/255 with ~1700 ticks
                # a sample, the robot backing away at 0.63 m/s whatever the COAC asks.
                # Braking (pins 1,1, duty 0) instead slows the wheel on its own back-EMF and
                # can never turn it backwards. The integral's lower bound is then 0 (above).
                w.u = 0.0
                self._write_pins(side, True, True)
                continue
            # Pins as the C leaves them after "forward; if u==0 coast; if u<0 reverse"
            # (the twin writes the final pair once instead of the sequence).
            self._write_pins(side, *pins_for(w.u))
            if w.u < 0:
                w.u = -w.u
        for side in SIDES:
            w = self.wheel(side)
            w.tmp = int(w.u)        # (BYTE)uDX: float -> byte truncates toward zero
            self._regs.write_pulse_width(side, w.tmp)

    # --- I2C slave face ------------------------------------------------------------------
    def on_write(self, frame: object) -> None:     # anything a bus may deliver: non-bytes are counted
        """I2CHW_WR_COMPLETE: ``switch (abBuffer[1])``. Never raises.

        As the C, the start and stop bytes are not checked and the bytes land in the
        32-byte ``abBuffer`` over the previous write (a REMOTE shorter than 4 bytes
        uses stale speed bytes). A write without a type byte (< 2 bytes) is counted in
        ``rejected`` and ignored. Writes that :class:`MotorCommand` would reject are
        acted on but counted in ``nonconforming``.
        """
        if not isinstance(frame, (bytes, bytearray, memoryview)):
            self.rejected += 1
            return
        frame = bytes(frame)
        if len(frame) < 2:
            self.rejected += 1
            return
        try:
            MotorCommand.decode(frame)
        except ProtocolError:
            self.nonconforming += 1
        data = frame[:I2C_BUFFER_LENGTH]    # I2CHW_InitWrite(abBuffer, 32): the rest is lost
        self.abBuffer[:len(data)] = data
        msg_type = self.abBuffer[1]
        if msg_type == MsgType.STOP:
            self._stop_timer()
            self._clear_encoder_counters()      # MisuraEncoder1 = MisuraEncoder2 = 0
            for side in SIDES:
                self.wheel(side).reset_stop()
            self._all_pins_low()
            self._pwm_zero()
            # engine_on is left as it was (as the C).
        elif msg_type == MsgType.GO:
            for side in SIDES:
                self.wheel(side).reset_go()
            self._start_counting()
            self._start_timer()
            # engine_on is left as it was (as the C).
        elif msg_type == MsgType.REMOTE:
            # "805 tacche a colpo = 0.3 m/s"
            self.DX.RifVel = int(self.abBuffer[2] * SPEED_BYTE_TICKS)
            self.SX.RifVel = int(self.abBuffer[3] * SPEED_BYTE_TICKS)
            moving = self.DX.RifVel != 0 or self.SX.RifVel != 0
            if moving and self.engine_on == 0:
                for side in SIDES:
                    self.wheel(side).reset_go()
                self.engine_on = 0x01
                self._start_counting()
                self._start_timer()
            elif not moving and self.engine_on != 0:
                self._stop_timer()
                self._clear_encoder_counters()
                for side in SIDES:
                    self.wheel(side).reset_stop()
                self.engine_on = 0x00
                if self.brake_on_zero_remote:
                    # OPT-IN DEVIATION (docs/design/firmware.md, PSoC_APF and PSoC_MOTOR): both references zero
                    # are held by braking. The C opens the bridge (all pins low) and the robot
                    # coasts on its gearbox friction: 9.4 cm from cruise on the twin's plant.
                    for side in SIDES:
                        self._write_pins(side, True, True)
                else:
                    self._all_pins_low()
                self._pwm_zero()
        else:
            # "comando sconosciuto": all four H-bridge inputs high (brake), timer stopped.
            # Deviation: the C writes M2A/M2B into PRT2DR (port 2) instead of PRT1DR,
            # so its left wheel kept its pins; the twin brakes both, as the comment says.
            for side in SIDES:
                self._write_pins(side, True, True)
            self._stop_timer()

    def on_read(self, n: int = 3) -> bytes:
        """I2CHW_InitRamRead(outBuffer, 3): ``05 06 07``; 0xFF past the end."""
        n = max(0, int(n))
        return self.outBuffer[:n] + b"\xff" * max(0, n - len(self.outBuffer))

    # --- helpers ---------------------------------------------------------------------
    def _write_pins(self, side: str, a: bool, b: bool) -> None:
        self.wheel(side).pins = (a, b)
        self._regs.write_pins(side, a, b)

    def _all_pins_low(self) -> None:
        for side in SIDES:
            self._write_pins(side, False, False)

    def _pwm_zero(self) -> None:
        for side in SIDES:
            self.wheel(side).tmp = 0
            self._regs.write_pulse_width(side, 0)

    def _clear_encoder_counters(self) -> None:
        for side in SIDES:
            self._regs.read_encoder(side)

    def _start_counting(self) -> None:
        """OPT-IN DEVIATION (docs/design/firmware.md, PSoC_APF and PSoC_MOTOR): a (re)start clears the counters.

        The C clears them only at STOP and REMOTE 0,0, so the first sample after a start
        holds every edge counted while the loop was off -- a robot that stopped at 0.3 m/s
        and coasted, thousands of edges. ``e = ref - ticks`` is then hugely negative, u
        saturates in reverse, and because the encoders carry no direction the reversed
        wheel reads as *more* speed: the robot drives backwards at full duty for good. On
        the C as printed this happens whenever a robot coasts out of its goal circle.
        """
        if self.clear_counters_on_start:
            self._clear_encoder_counters()

    def _start_timer(self) -> None:
        self.timer_running = True
        self._timer.start()

    def _stop_timer(self) -> None:
        self.timer_running = False
        self._timer.stop()
