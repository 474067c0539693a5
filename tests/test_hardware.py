"""Hardware models: the IR rangefinder chain (MuJoCo rangefinder -> Sharp -> ADC) and the H-bridge."""

from __future__ import annotations

import numpy as np
import pytest

from rain_twin import names
from rain_twin.firmware.psoc_apf import adc_to_volts, ir_byte, ir_distance_cm
from rain_twin.hardware.ir import IR_NOISE_V, IrArray, adc_counts, sharp_voltage
from rain_twin.hardware.motor import BATTERY_V, Bridge, WheelDrive
from rain_twin.world.assembly import RobotSpec, compile_world

EAST_WALL_INNER_X = 0.90     # models/arena/arena.xml: wall_east centre 0.91, half-thickness 0.01
S3 = names.IR_SENSORS.index("ir_s3_front")
S3_FORWARD_OFFSET = 0.07     # the site sits on the chassis' front face


def facing_wall(distance_m: float):
    """A robot in the lab, facing the east wall with S3 ``distance_m`` from its face."""
    world = compile_world([RobotSpec(1, EAST_WALL_INNER_X - S3_FORWARD_OFFSET - distance_m, 0.0, 0.0)])
    return world, IrArray(world.model, world.data, 1, np.random.default_rng(0))


@pytest.mark.parametrize("d_cm", [10, 20, 30, 40])
def test_s3_rangefinder_reads_the_wall_distance_within_5mm(d_cm):
    _, ir = facing_wall(d_cm / 100)
    assert ir.range_m(S3) == pytest.approx(d_cm / 100, abs=0.005)


@pytest.mark.parametrize("d_cm", [10, 20, 30, 40])
def test_sharp_chain_round_trips_within_its_noise(d_cm):
    _, ir = facing_wall(d_cm / 100)
    ir.select(S3)
    readings = np.array([ir_distance_cm(adc_to_volts(ir.read())) for _ in range(200)])
    # noise-free chain: only the ADC's quantisation
    v = sharp_voltage(d_cm)
    assert ir_distance_cm(adc_to_volts(adc_counts(v))) == pytest.approx(d_cm, abs=0.5)
    # with noise: the mean is unbiased and the spread matches 10 mV through the local slope
    slope = abs(ir_distance_cm(v + 0.001) - ir_distance_cm(v - 0.001)) / 0.002   # cm per V
    assert readings.mean() == pytest.approx(d_cm, abs=max(0.5, 0.5 * slope * IR_NOISE_V))
    assert readings.std() < 2.0 * slope * IR_NOISE_V + 0.5


def test_beyond_50cm_or_no_hit_is_nothing_in_range():
    for d in (0.55, 0.7):
        _, ir = facing_wall(d)
        ir.select(S3)
        assert all(ir_byte(ir_distance_cm(adc_to_volts(ir.read()))) == 255 for _ in range(50))
    # S1 (right side) looks along the arena: no hit within the Sharp's range
    world = compile_world([RobotSpec(1, 0.0, 0.0, np.pi / 2)], arena="open_floor")
    ir = IrArray(world.model, world.data, 1, np.random.default_rng(0))
    assert ir.range_m(0) < 0       # MuJoCo: -1 for no hit
    ir.select(0)
    assert ir_byte(ir_distance_cm(adc_to_volts(ir.read()))) == 255


def test_dead_sensor_reads_nothing_in_range():
    world, _ = facing_wall(0.15)
    ir = IrArray(world.model, world.data, 1, np.random.default_rng(0), dead=frozenset({S3}))
    ir.select(S3)
    assert ir_byte(ir_distance_cm(adc_to_volts(ir.read()))) == 255


def test_ir_noise_is_seeded():
    def draws(seed):
        world, _ = facing_wall(0.25)
        ir = IrArray(world.model, world.data, 1, np.random.default_rng(seed))
        ir.select(S3)
        return [ir.read() for _ in range(30)]

    assert draws(3) == draws(3)
    assert draws(3) != draws(4)


def test_h_bridge_pins_set_voltage_and_back_emf():
    world = compile_world([RobotSpec(1, 0.0, 0.0)])
    wd = WheelDrive.attach(world.model, world.data, 1)
    br = wd.bridges["DX"]
    wd.write_pulse_width("DX", 255)
    wd.write_pins("DX", True, False)
    assert br.state is Bridge.FORWARD and br.voltage == pytest.approx(BATTERY_V)
    assert world.data.ctrl[br.actuator_id] == pytest.approx(1.0)
    wd.write_pins("DX", False, True)
    assert world.data.ctrl[br.actuator_id] == pytest.approx(-1.0)
    wd.write_pins("DX", False, False)          # coast: open winding, no back-EMF
    assert world.data.ctrl[br.actuator_id] == 0.0
    assert world.model.actuator_biasprm[br.actuator_id, 2] == 0.0
    wd.write_pins("DX", True, True)            # brake: shorted winding, back-EMF only
    assert world.data.ctrl[br.actuator_id] == 0.0
    assert world.model.actuator_biasprm[br.actuator_id, 2] < 0.0
    wd.write_pulse_width("DX", 400)            # PWM8 saturates at 255
    assert br.duty == 255
