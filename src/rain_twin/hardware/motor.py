"""The wheel drive: DC gearmotor, L298 H-bridge, and the wheel encoder.

The motor itself is MuJoCo's ``general`` actuator in models/rain2.xml, which expresses
the DC gearmotor exactly: wheel torque = eta G k_t (V - G k_e omega) / R with
V = duty * 7.2 V, minus the gearbox's dry friction (the wheel joint's ``frictionloss``).
``ctrl`` is the signed duty fraction in [-1, 1]; the back-EMF term is the actuator's affine
velocity bias. What the XML cannot say -- the H-bridge's coast, where the open winding
carries no current and so no back-EMF torque -- is done here by switching that bias off.

These are the only classes that write a robot's MuJoCo actuators or read its wheels.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import mujoco

from rain_twin.core import names, units

# DC gearmotor: the class of the Pololu "75:1 Micro Metal Gearmotor LP 6V" (items 2360/2209),
# figures from Pololu's "Micro Metal Gearmotors" datasheet, Rev 2.0 (May 2018), performance
# summary, LP 6V rows. The thesis names no motor; docs/design/plant.md derives every
# number below from these five. models/rain2.xml holds the derived ones (test_model checks it).
BATTERY_V = 7.2            # eq. 4.4
DATASHEET_V = 6.0          # rated voltage of the datasheet figures
GEAR_RATIO = 75.81         # 75.81:1 spur gearbox
NO_LOAD_RPM = 180.0        # output shaft, at 6 V
NO_LOAD_CURRENT_A = 0.02   # at 6 V (LP 6V motors, all ratios)
STALL_CURRENT_A = 0.36     # extrapolated, at 6 V
STALL_TORQUE_NM = 6.4e-3 * 9.80665   # 6.4 kg mm at the output shaft, extrapolated, at 6 V
ROTOR_INERTIA = 2.0e-8     # kg m^2: not published; an 8 mm x 9 mm iron-core rotor (docs/design/plant.md)
PWM_LEVELS = 255           # 8-bit PWM8: duty 0..255

MOTOR_R = DATASHEET_V / STALL_CURRENT_A                                          # 16.7 ohm
_NO_LOAD_MOTOR_RAD_S = NO_LOAD_RPM * GEAR_RATIO * 2 * math.pi / 60
MOTOR_KE = (DATASHEET_V - NO_LOAD_CURRENT_A * MOTOR_R) / _NO_LOAD_MOTOR_RAD_S    # 3.97 mV s/rad
MOTOR_KT = MOTOR_KE                                                              # SI units
# The no-load current is the whole drag of motor and gearbox at no load: power balance makes
# it G k_t I_0 at the output, the wheel joint's dry friction (frictionloss) -- also what a
# coasting wheel, back-driving the train, has to overcome. Output torque is then
# eta G k_t I - GEAR_FRICTION_NM; the datasheet's stall torque fixes eta.
GEAR_FRICTION_NM = GEAR_RATIO * MOTOR_KT * NO_LOAD_CURRENT_A                       # 6.0 mN m
GEAR_EFFICIENCY = (STALL_TORQUE_NM + GEAR_FRICTION_NM) / (GEAR_RATIO * MOTOR_KT * STALL_CURRENT_A)  # 0.64
MOTOR_GAIN = GEAR_EFFICIENCY * GEAR_RATIO * MOTOR_KT / MOTOR_R * BATTERY_V          # N m per unit duty
MOTOR_BACK_EMF = GEAR_EFFICIENCY * GEAR_RATIO ** 2 * MOTOR_KT * MOTOR_KE / MOTOR_R  # N m s / rad
ARMATURE = ROTOR_INERTIA * GEAR_RATIO ** 2                                         # kg m^2 at the wheel
# free-running rim speed at full duty, 7.2 V, friction included
NO_LOAD_SPEED_MPS = (MOTOR_GAIN - GEAR_FRICTION_NM) / MOTOR_BACK_EMF * units.WHEEL_RADIUS_M   # 0.65 m/s
STALL_TORQUE_7V2_NM = MOTOR_GAIN - GEAR_FRICTION_NM                                  # at the wheel
DEAD_BAND_DUTY = GEAR_FRICTION_NM / MOTOR_GAIN * PWM_LEVELS   # duty that friction holds a wheel at


class Bridge(enum.Enum):
    """L298 half-bridge pair states, from the direction pins (A, B)."""

    COAST = (False, False)
    FORWARD = (True, False)
    REVERSE = (False, True)
    BRAKE = (True, True)


@dataclass
class HBridge:
    """One L298 channel driving one wheel's motor actuator.

    Pins (A, B): (1,0) forward, (0,1) reverse, (0,0) coast (winding open, no torque),
    (1,1) brake (winding shorted: only the back-EMF torque). ``duty`` is the PWM8 pulse
    width 0..255 on the enable line.
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    actuator_id: int
    state: Bridge = Bridge.COAST
    duty: int = 0

    def __post_init__(self) -> None:
        self._apply()

    def write_pins(self, a: bool, b: bool) -> None:
        self.state = Bridge((bool(a), bool(b)))
        self._apply()

    def write_pulse_width(self, duty: int) -> None:
        self.duty = max(0, min(PWM_LEVELS, int(duty)))
        self._apply()

    @property
    def voltage(self) -> float:
        """Mean voltage across the winding while driven (0 in coast and brake)."""
        frac = self.duty / PWM_LEVELS
        if self.state is Bridge.FORWARD:
            return frac * BATTERY_V
        if self.state is Bridge.REVERSE:
            return -frac * BATTERY_V
        return 0.0

    def _apply(self) -> None:
        self.data.ctrl[self.actuator_id] = self.voltage / BATTERY_V
        coast = self.state is Bridge.COAST
        self.model.actuator_biasprm[self.actuator_id, 2] = 0.0 if coast else -MOTOR_BACK_EMF


@dataclass
class Encoder:
    """Wheel encoder: integer edges from the wheel angle, 4800 per revolution.

    ``count`` is the signed quadrature position, floor(angle * ticks/rad); ``read()`` is
    what PSoC_MOTOR's event-based counter gives at each timer interrupt: the edges seen
    since the last read (a magnitude -- the thesis counts edges of one channel through a
    digital inverter, with no direction). Edges are counted from the angle at the read,
    so a direction reversal inside one 100 ms sample is not counted twice.
    """

    data: mujoco.MjData
    qpos_adr: int
    _last: int = 0

    def __post_init__(self) -> None:
        self._last = self.count

    @property
    def angle(self) -> float:
        return float(self.data.qpos[self.qpos_adr])

    @property
    def count(self) -> int:
        return math.floor(self.angle * units.TICKS_PER_RAD)

    def read(self) -> int:
        now = self.count
        edges = abs(now - self._last)
        self._last = now
        return edges


@dataclass
class WheelDrive:
    """Both wheels of one robot: H-bridges and encoders by side ("DX" right, "SX" left)."""

    bridges: dict[str, HBridge]
    encoders: dict[str, Encoder]

    @classmethod
    def attach(cls, model: mujoco.MjModel, data: mujoco.MjData, robot_id: int) -> "WheelDrive":
        sides = {"DX": "right", "SX": "left"}
        bridges = {s: HBridge(model, data, model.actuator(names.robot(robot_id, names.MOTORS[w])).id)
                   for s, w in sides.items()}
        encoders = {}
        for s, w in sides.items():
            jid = model.joint(names.robot(robot_id, names.WHEEL_JOINTS[w])).id
            encoders[s] = Encoder(data, int(model.jnt_qposadr[jid]))
        return cls(bridges, encoders)

    # the PSoC_MOTOR register face (psoc/psoc_motor.py's MotorRegisters protocol)
    def read_encoder(self, side: str) -> int:
        return self.encoders[side].read()

    def write_pins(self, side: str, a: bool, b: bool) -> None:
        self.bridges[side].write_pins(a, b)

    def write_pulse_width(self, side: str, duty: int) -> None:
        self.bridges[side].write_pulse_width(duty)
