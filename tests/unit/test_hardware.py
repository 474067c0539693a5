"""Hardware models: the Sharp GP2D12 chain (beam rays -> characteristic -> hold -> ADC) and the H-bridge."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from rain_twin.core import names
from rain_twin.psoc import psoc_apf
from rain_twin.psoc.psoc_apf import PWM_PERIOD_S, PsocApf, adc_to_volts, ir_byte, ir_distance_cm
from rain_twin.hardware import ir
from rain_twin.hardware.ir import IR_NOISE_V, IrArray, adc_counts, gp2d12_voltage, psd_combine
from rain_twin.hardware.motor import BATTERY_V, Bridge, WheelDrive
from rain_twin.world.assembly import Obstacle, RobotSpec, compile_world
from rain_twin.sim.scheduler import Scheduler
from rain_twin.world.assembly import mujoco_scheduler

EAST_WALL_INNER_X = 0.90     # models/arena/arena.xml: wall_east centre 0.91, half-thickness 0.01
S3 = names.IR_SENSORS.index("ir_s3_front")
S3_FORWARD_OFFSET = 0.07     # the site sits on the chassis' front face


def facing_wall(distance_m: float, seed: int = 0, **kw):
    """A robot in the lab, facing the east wall with S3 ``distance_m`` from its face."""
    world = compile_world([RobotSpec(1, EAST_WALL_INNER_X - S3_FORWARD_OFFSET - distance_m, 0.0, 0.0)])
    sched = mujoco_scheduler(world.model, world.data)
    return world, sched, IrArray(world.model, world.data, 1, np.random.default_rng(seed), sched, **kw)


def firmware_cm(volts: float) -> float:
    """What PSoC_APF computes from a sensor voltage: ADC, then the thesis's fit."""
    return ir_distance_cm(adc_to_volts(adc_counts(volts)))


def run_to(sched: Scheduler, t_s: float) -> None:
    """Advance to the first physics step at or after ``t_s``."""
    sched.run_until(math.ceil(t_s / sched.timestep - 1e-9) * sched.timestep)


def held_outputs(sched: Scheduler, sensor: IrArray, channel: int, n: int) -> list[float]:
    """Power ``channel`` and collect the outputs of its next ``n`` measurements."""
    sensor.select(channel)
    out = []
    for _ in range(n):
        target = sensor.measurements + 1
        while sensor.measurements < target:
            run_to(sched, sched.now + sched.timestep)
        run_to(sched, sched.now + ir.OUTPUT_DELAY_S + sensor.period_s[channel] / 2)
        out.append(sensor.output_voltage(channel))
    return out


def test_adc_constants_agree_with_the_firmware_defines():
    assert ir.ADC_VREF_V == psoc_apf.VREF
    assert (ir.ADC_MIN_CODE, ir.ADC_MAX_CODE) == (psoc_apf.ADC_MIN, psoc_apf.ADC_MAX)
    assert adc_counts(0.0) == -1024 and adc_counts(2.5) == 0 and adc_counts(5.0) == 1023


def test_characteristic_within_the_gp2d12_datasheet_band():
    # Vo(80 cm) = 0.25..0.55 V, dVo(80 -> 10 cm) = 1.75..2.25 V (typ 0.40, 2.00)
    assert gp2d12_voltage(80.0) == pytest.approx(0.40, abs=0.02)
    assert 1.75 <= gp2d12_voltage(10.0) - gp2d12_voltage(80.0) <= 2.25
    assert gp2d12_voltage(10.0) - gp2d12_voltage(80.0) == pytest.approx(2.0, abs=0.05)


def test_characteristic_peaks_below_10cm_and_folds_back():
    d = np.linspace(0.0, 80.0, 1601)
    v = np.array([gp2d12_voltage(x) for x in d])
    peak = d[np.argmax(v)]
    assert 8.0 <= peak <= 10.0 and 2.40 <= v.max() <= 2.55          # ~2.45 V just inside 10 cm
    assert np.all(np.diff(v[d <= ir.D_PEAK_CM]) > 0)                 # fold-back: rises to the peak
    assert np.all(np.diff(v[d >= ir.D_PEAK_CM]) < 0)                 # then the 1/(d+d0) fall
    assert gp2d12_voltage(0.0) == ir.V_NO_RETURN                     # touching: no light returns
    # the fold-back reads as farther: 3 cm gives what 20 cm gives, within 0.01 V
    assert gp2d12_voltage(3.0) == pytest.approx(gp2d12_voltage(20.0), abs=0.01)
    # the firmware can never compute less than the peak's 8.6 cm (byte 43)
    assert ir_byte(firmware_cm(ir.V_PEAK)) == 43


@pytest.mark.parametrize("d_cm", [-1.0, 80.5, 150.0, 500.0])
def test_far_field_and_no_hit_give_the_no_return_level_read_as_nothing(d_cm):
    assert gp2d12_voltage(d_cm) == ir.V_NO_RETURN
    assert psd_combine([d_cm] * 5) == ir.V_NO_RETURN
    assert ir_byte(firmware_cm(ir.V_NO_RETURN)) == 255


# The thesis's fit is the firmware's calibration of its own unit; against a datasheet-typical
# GP2D12 it reads short by at most 15 % over 10..40 cm (-4.4 cm at 30 cm; docs/design/plant.md).
FIT_TOLERANCE = 0.15


@pytest.mark.parametrize("d_cm", [10, 20, 30, 40])
def test_wall_read_back_through_the_firmware_fit(d_cm):
    world, sched, sensor = facing_wall(d_cm / 100)
    assert sensor.range_m(S3) == pytest.approx(d_cm / 100, abs=0.005)
    assert np.allclose(sensor.ray_ranges_m(S3), d_cm / 100, atol=0.005)   # a flat wall fills the beam
    # noise-free: the fit against the datasheet-typical curve, plus the ADC's quantisation
    assert firmware_cm(sensor.true_voltage(S3)) == pytest.approx(d_cm, rel=FIT_TOLERANCE)
    # with the sensor's noise: the mean of 60 measurements, within the tolerance plus 3 standard errors
    cms = np.array([firmware_cm(v) for v in held_outputs(sched, sensor, S3, 60)])
    assert abs(cms.mean() - d_cm) <= FIT_TOLERANCE * d_cm + 3 * cms.std() / math.sqrt(len(cms))


def test_noise_is_gaussian_of_the_stated_rms_and_independent_of_distance():
    for d_cm in (15, 35):
        world, sched, sensor = facing_wall(d_cm / 100, seed=7)
        v = np.array(held_outputs(sched, sensor, S3, 300))
        v0 = sensor.true_voltage(S3)
        assert v.mean() == pytest.approx(v0, abs=3 * IR_NOISE_V / math.sqrt(len(v)))
        assert v.std() == pytest.approx(IR_NOISE_V, rel=0.15)     # 300 samples: std of std ~4 %


def test_same_seed_same_measurements_other_seed_other():
    def draws(seed):
        world, sched, sensor = facing_wall(0.25, seed=seed)
        return sensor.period_s, held_outputs(sched, sensor, S3, 20)

    assert draws(3) == draws(3)
    assert draws(3) != draws(4)


def test_measurement_cycle_holds_the_output_between_measurements():
    world, sched, sensor = facing_wall(0.20, seed=1)
    period = sensor.period_s[S3]
    assert abs(period - ir.MEASUREMENT_PERIOD_S) <= ir.MEASUREMENT_PERIOD_TOL_S
    sensor.select(S3)
    assert sensor.output_voltage(S3) == ir.V_NO_RETURN              # "unstable output" at power-on
    first_out = period + ir.OUTPUT_DELAY_S
    run_to(sched, first_out)
    v1 = sensor.output_voltage(S3)
    assert firmware_cm(v1) == pytest.approx(18.3, abs=2.0)           # 20 cm through the fit
    # move the robot 10 cm back: the output keeps the last measurement until the next one is out
    qadr = world.model.jnt_qposadr[world.model.joint(names.robot_root_joint(1)).id]
    world.data.qpos[qadr] -= 0.10
    mujoco.mj_forward(world.model, world.data)
    assert sensor.output_voltage(S3) == v1
    assert sensor.true_voltage(S3) < v1 - 0.2
    run_to(sched, 2 * period + ir.OUTPUT_DELAY_S)
    assert firmware_cm(sensor.output_voltage(S3)) == pytest.approx(25.5, abs=3.0)   # 30 cm now


def test_the_psoc_read_67ms_after_power_on_always_sees_a_completed_measurement():
    slowest_first_output = ir.MEASUREMENT_PERIOD_S + ir.MEASUREMENT_PERIOD_TOL_S + ir.OUTPUT_DELAY_S
    assert slowest_first_output == pytest.approx(0.0529) and slowest_first_output < PWM_PERIOD_S
    # on the twin: the APF's round robin over 2 s, every read is of a held measurement
    world, sched, sensor = facing_wall(0.20, seed=2)
    apf = PsocApf(sensor)
    reads = []
    real_read = sensor.read

    def spy():
        reads.append(sensor.measurements)
        return real_read()

    sensor.read = spy
    sched.every(PWM_PERIOD_S, apf.PWM_interrupt, name="apf")
    sched.run_until(2.0)
    assert len(reads) == 29 and min(reads) >= 1
    assert 86 <= apf.outBuffer[S3] <= 100                          # 20 cm: byte 93 +- noise


def test_measurements_nobody_reads_are_not_cast_and_the_reads_are_the_same():
    # the APF's round robin over 2 s with noise, the IR told its reader or not: every ADC read
    # and the noise stream after it are the same; the told one skips the uncast measurements'
    # events (a unit slower than 31 ms measures twice a window, and its second output comes
    # after the 67 ms read)
    def run(tell: bool):
        world, sched, sensor = facing_wall(0.20, seed=5)
        apf = PsocApf(sensor)
        reads = []
        real_read = sensor.read
        sensor.read = lambda: reads.append(real_read()) or reads[-1]
        task = sched.every(PWM_PERIOD_S, apf.PWM_interrupt, name="apf")
        if tell:
            sensor.reader = task
        sched.run_until(2.0)
        return reads, sched.tasks_run, sensor.unread, float(sensor.rng.random())

    plain, told = run(False), run(True)
    assert told[0] == plain[0] and len(plain[0]) == 29
    assert told[3] == plain[3]                       # the noise drawn in the same order
    assert plain[2] == 0 and told[2] > 0
    assert told[1] == plain[1] - told[2]             # one event fewer per uncast measurement


def _beam_world(edge_m: float, dist_m: float = 0.20):
    """Open floor, robot at the origin facing +x; a block whose near face is ``dist_m`` ahead
    of S3 and whose edge is ``edge_m`` to the left (+y) of S3's axis."""
    block = Obstacle("block", 0.07 + dist_m + 0.05, edge_m + 0.10, 0.10, 0.20)
    world = compile_world([RobotSpec(1, 0.0, 0.0, 0.0)], [block], arena="open_floor")
    sched = mujoco_scheduler(world.model, world.data)
    return IrArray(world.model, world.data, 1, np.random.default_rng(0), sched)


def test_beam_width_sees_an_edge_slightly_off_axis():
    sensor = _beam_world(edge_m=0.003)          # the centre ray passes 3 mm beside the edge
    r = sensor.ray_ranges_m(S3)
    assert r[ir.BEAM_RAYS // 2] < 0 and (r[-2:] > 0).all()          # edge rays hit
    assert firmware_cm(sensor.true_voltage(S3)) == pytest.approx(18.3, abs=1.0)   # seen at 20 cm
    # beyond the beam's half-width (3 mm + 20 cm x tan 1.5 deg = 8 mm): not seen
    far = _beam_world(edge_m=0.02)
    assert (far.ray_ranges_m(S3) < 0).all() and far.true_voltage(S3) == ir.V_NO_RETURN


def test_nearest_surface_in_the_beam_dominates_the_psd():
    # two rays on a post at 15 cm, three on a wall at 40 cm: the 1/d^2 light of the post wins
    v = psd_combine([40, 40, 40, 15, 15], [0.5, 1, 1, 1, 0.5])
    assert firmware_cm(v) < 17.0
    assert gp2d12_voltage(40) < v < gp2d12_voltage(15)


def test_dead_and_unpowered_sensors_read_nothing_in_range():
    world, sched, sensor = facing_wall(0.15, dead=frozenset({S3}))
    assert ir_byte(firmware_cm(sensor.output_voltage(S3))) == 255
    sensor.select(S3)
    sched.run_until(0.1)
    assert sensor.read() == -1024 and ir_byte(ir_distance_cm(adc_to_volts(sensor.read()))) == 255
    sensor.select(0)
    assert sensor.output_voltage(S3) == ir.DEAD_SENSOR_V             # unpowered: no output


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
