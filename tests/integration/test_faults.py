"""Faults a scenario can inject: each has an effect, shows up on /faults and in the summary."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from rain_twin.scenario import schema as scenario
from rain_twin.analysis import read_log
from rain_twin.core.errors import UserError
from rain_twin.hardware.motor import MOTOR_GAIN, NO_LOAD_SPEED_MPS
from rain_twin.apps.run import ScenarioRun, run_scenario
from rain_twin.core.units import WHEEL_RADIUS_M

GAP = replace(scenario.load("gap_passage"), localization="truth")
# The hardest the thesis robot can hit: both motors at stall pushing through the wheels,
# plus its momentum at the fastest the C drives it (0.71 kg at full duty, the gearmotors'
# no-load speed, 0.65 m/s: PSoC_MOTOR's reverse runaway reaches it) stopped within the
# contact's time constant (solref 4 ms in models/rain2.xml).
ROBOT_MASS_KG = 0.71
CONTACT_TIMECONST_S = 0.004
MAX_IMPACT_N = 2 * MOTOR_GAIN / WHEEL_RADIUS_M + ROBOT_MASS_KG * NO_LOAD_SPEED_MPS / CONTACT_TIMECONST_S


def _run(tmp_path, **faults):
    sc = replace(GAP, **faults)
    run = ScenarioRun(sc, tmp_path, render=False, progress=False)
    result = run.run()
    return run, result, read_log(result.mcap, bulk=True)


def _faults(log, kind):
    return [r for r in log.topics.get("/faults").rows if r["kind"] == kind] if "/faults" in log.topics else []


@pytest.mark.parametrize("burst_s", [0.0, 1.0])
def test_localization_dropout_rate_and_bursts(tmp_path, burst_s):
    run, result, log = _run(tmp_path, localization_dropout=0.3, localization_burst_s=burst_s, duration_s=20.0)
    dropped = _faults(log, "localization_dropout")
    received = result.summary["robots"]["1"]["localizations_received"]
    rate = len(dropped) / (len(dropped) + received)
    assert 0.15 < rate < 0.45, rate                      # ~0.3 over ~100-200 localisations
    assert result.summary["faults"]["localization_dropout"] == len(dropped)
    # bursts: the lost localisations come in runs
    t = np.array([log.topics["/faults"].t[i] for i, r in enumerate(log.topics["/faults"].rows)
                  if r["kind"] == "localization_dropout"])
    runs = np.split(t, np.nonzero(np.diff(t) > 0.15)[0] + 1)
    mean_run = np.mean([len(r) for r in runs])
    if burst_s:
        assert mean_run > 4, mean_run                    # ~10 localisations per 1 s burst
    else:
        assert mean_run < 2, mean_run


def test_radio_loss_and_latency(tmp_path):
    base_run, base, _ = _run(tmp_path / "a", duration_s=6.0)
    lossy_run, lossy, log = _run(tmp_path / "b", duration_s=6.0, radio_loss=0.5, radio_latency_s=0.02)
    rx = lossy_run.robots[1].receiver
    assert rx.latency_s == pytest.approx(base_run.robots[1].receiver.latency_s + 0.02)
    assert 0.35 < rx.stats.lost / rx.stats.sent < 0.65
    assert (lossy.summary["robots"]["1"]["localizations_received"]
            < 0.7 * base.summary["robots"]["1"]["localizations_received"])
    assert lossy.summary["faults"]["radio"] == 1


def test_ir_noise_and_a_dead_sensor(tmp_path):
    run, result, log = _run(tmp_path, duration_s=8.0, ir_noise_v=0.05, ir_dead=((1, 3),))
    assert run.robots[1].ir.noise_v == 0.05 and run.robots[1].ir.dead == frozenset({2})
    ir = [list(map(int, b)) for b in log.ir(1)[1]]
    assert ir and all(b[2] == 255 for b in ir)           # S3 reads "nothing in range" throughout
    assert any(b[4] < 255 or b[3] < 255 or b[1] < 255 for b in ir)   # the others still see the blocks
    assert result.summary["faults"]["ir_dead"] == 1 and result.summary["faults"]["ir_noise"] == 1


def test_an_i2c_slave_that_nacks_stops_the_robot_without_a_crash(tmp_path):
    run, result, log = _run(tmp_path, duration_s=6.0, i2c_nack=((1, "apf", 3.0),))
    assert result.summary["faults"]["i2c_nack"] == 1
    i2c = log.topics["/rain1/i2c"]
    late = [r for t, r in zip(i2c.t, i2c.rows) if t > 3.1 and r["addr"] == 0x11]
    assert late and not any(r["acked"] for r in late)
    # with the APF silent the COAC reads 0xFF (the pull-ups) and the robot stops
    p = log.poses[1]
    moved_late = math.hypot(p.x[-1] - p.x[p.t > 4.0][0], p.y[-1] - p.y[p.t > 4.0][0])
    assert moved_late < 0.03
    assert run.robots[1].bus is not None


def test_motor_imbalance_is_corrected_by_the_pid(tmp_path):
    run, result, log = _run(tmp_path, duration_s=4.0, motor_imbalance=0.3)
    w = log.wheels(1)
    duty_dx, duty_sx = w.column("duty_dx"), w.column("duty_sx")
    ref_dx, ref_sx = w.column("ref_dx"), w.column("ref_sx")
    straight = (ref_dx == ref_sx) & (ref_dx > 0)
    assert straight.sum() >= 3
    # the weaker left motor needs more duty for the same reference
    assert np.median(duty_sx[straight][1:]) > 1.15 * np.median(duty_dx[straight][1:])
    assert result.summary["faults"]["motor_imbalance"] == 1


def test_wheel_slip_from_low_tyre_friction(tmp_path):
    from rain_twin.core.units import TICKS_PER_M

    def slip(run, result, log) -> float:
        """Encoder distance over the distance the chassis really covered, minus one."""
        w = log.wheels(1)
        wheel_m = (np.nansum(w.column("ticks_dx")) + np.nansum(w.column("ticks_sx"))) / 2 / TICKS_PER_M
        return wheel_m / result.summary["robots"]["1"]["path_length_m"] - 1.0

    nominal = slip(*_run(tmp_path / "a", duration_s=6.0))
    run, result, log = _run(tmp_path / "b", duration_s=6.0, tyre_friction=0.05)
    m = run.world.model
    assert m.geom_friction[m.geom("rain1/wheel_left_collision").id, 0] == pytest.approx(0.05)
    slippery = slip(run, result, log)
    assert abs(nominal) < 0.03, nominal
    assert slippery > nominal + 0.04, (slippery, nominal)
    assert result.summary["faults"]["wheel_slip"] == 1


@pytest.mark.unit
def test_fault_keys_are_validated(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name="x"\nseed=1\nduration_s=5.0\n[faults]\nir_dead=[{robot=2, sensor=3}]\n'
                   '[[robots]]\nid=1\nstart=[0,0,0]\ngoal=[0.3,0]\n')
    with pytest.raises(UserError, match=r"faults.ir_dead\[0\].robot' = 2"):
        scenario.load(str(bad))
    bad.write_text('name="x"\nseed=1\nduration_s=5.0\n[faults]\ni2c_nack=[{robot=1, slave="gpu"}]\n'
                   '[[robots]]\nid=1\nstart=[0,0,0]\ngoal=[0.3,0]\n')
    with pytest.raises(UserError, match="slave' = 'gpu': expected one of grp, apf, motor"):
        scenario.load(str(bad))


def _lossy_gap_passage(tmp_path, seeds: int) -> tuple[int, float]:
    reached, worst_force = 0, 0.0
    for seed in range(seeds):
        sc = replace(GAP, seed=seed, localization_dropout=0.3)
        out = tmp_path / f"s{seed}"
        r = run_scenario(sc, out, render=False, progress=False)
        reached += r.summary["robots"]["1"]["goal_reached"]
        contacts = read_log(r.mcap).contacts(1)
        if len(contacts):
            worst_force = max(worst_force, float(np.nanmax(contacts.column("force_n"))))
        (out / "run.mcap").unlink()
    return reached, worst_force


@pytest.mark.parametrize("seeds, need", [
    pytest.param(10, 9, marks=pytest.mark.system, id="9_of_10"),
    # the study (40 s): `pytest -m studies`; make test runs the 10-seed check above
    pytest.param(100, 95, marks=pytest.mark.slow, id="95_of_100"),
])
def test_gap_passage_with_30_percent_localisation_loss_reaches_the_goal(tmp_path, seeds, need):
    reached, worst_force = _lossy_gap_passage(tmp_path, seeds)
    assert reached >= need, reached
    assert worst_force <= MAX_IMPACT_N, worst_force     # never harder than the thesis robot could
