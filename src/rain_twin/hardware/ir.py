"""The five Sharp IR rangefinders and the PSoC_APF's analog front end.

Chain, per sensor: MuJoCo ``rangefinder`` (true range along the site's +z, -1 for no
hit) -> Sharp output voltage (the inverse of the thesis fit ``dist_cm = a e^(hV) +
c e^(dV)``, the sensor's characteristic the firmware inverts) + seeded Gaussian noise
-> 11-bit signed delta-sigma ADC ``acquisi = round((V - Vref) / Vref * 1024)``.
Beyond ``SHARP_MAX_RANGE_CM`` or with no hit the sensor outputs its far-field voltage,
which the firmware reads as "nothing within 50 cm" (byte 255).

:class:`IrArray` is the register face PSoC_APF sees (analog mux ``select`` + ADC
``read``) and is the only code that reads the rangefinders.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from rain_twin import names
from rain_twin.firmware.psoc_apf import ADC_MAX, ADC_MIN, VREF, ir_distance_cm

SHARP_MAX_RANGE_CM = 80.0            # GP2D12 datasheet range 10..80 cm; beyond: far-field output
SHARP_MIN_RANGE_CM = 4.0             # chosen: closer than this the twin clamps (the real one folds back)
IR_NOISE_V = 0.01                    # chosen: 10 mV rms output noise (GP2D12 ripple class)
DEAD_SENSOR_V = 0.0                  # a dead sensor drives no output

# The sensor's characteristic is the thesis fit the firmware inverts; tabulated once and
# read backwards (it decreases monotonically in V over the ADC's 0..5 V input).
_V_TABLE = np.linspace(0.0, 2.0 * VREF - 1e-3, 8192)
_D_TABLE = np.array([ir_distance_cm(v) for v in _V_TABLE])


def sharp_voltage(range_cm: float) -> float:
    """Noise-free Sharp output for a true range (cm); no hit is ``range_cm < 0``."""
    if range_cm < 0 or range_cm > SHARP_MAX_RANGE_CM:
        range_cm = SHARP_MAX_RANGE_CM
    range_cm = max(range_cm, SHARP_MIN_RANGE_CM)
    return float(np.interp(range_cm, _D_TABLE[::-1], _V_TABLE[::-1]))


def adc_counts(volts: float) -> int:
    """The 11-bit signed ADC (Vref = 2.5 V, input 0..5 V)."""
    return int(np.clip(round((volts - VREF) / VREF * 1024.0), ADC_MIN, ADC_MAX))


@dataclass
class IrArray:
    """One robot's five IR sensors S1..S5 behind the APF's analog mux and ADC.

    ``dead`` lists sensor indices (0..4) that output nothing (0 V, no noise: the firmware
    reads thousands of cm, "nothing in range") -- a fault a scenario can inject.
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    robot_id: int
    rng: np.random.Generator
    noise_v: float = IR_NOISE_V
    dead: frozenset[int] = frozenset()
    selected: int = 0
    _adr: list[int] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._adr = [int(self.model.sensor_adr[self.model.sensor(names.robot(self.robot_id, n)).id])
                     for n in names.IR_SENSORS]

    def range_m(self, index: int) -> float:
        """The rangefinder's true range for sensor ``index`` (0 = S1), -1 for no hit."""
        return float(self.data.sensordata[self._adr[index]])

    def voltage(self, index: int) -> float:
        if index in self.dead:
            return DEAD_SENSOR_V
        r = self.range_m(index)
        v = sharp_voltage(r * 100.0 if r >= 0 else -1.0)
        if self.noise_v > 0:
            v += self.noise_v * float(self.rng.standard_normal())
        return v

    # register face for firmware/psoc_apf.py (AMUX8_InputSelect + DELSIG11)
    def select(self, channel: int) -> None:
        self.selected = int(channel)

    def read(self) -> int:
        return adc_counts(self.voltage(self.selected))
