"""The webcam model (hardware/webcam.py): its statistics, its exposure, its blur, its determinism,
its [camera] table, and what it does to lost_localization's recognitions."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from rain_twin.core import names

from rain_twin.scenario import schema as scenario
from rain_twin.core.errors import UserError
from rain_twin.hardware.webcam import (FULL_WELL_E, READ_NOISE_E, BlurPath, Webcam, WebcamSpec,
                                    pwc_frame_budget_bytes)

H, W = 120, 160


def _uniform(level: float) -> np.ndarray:
    return np.full((H, W, 3), round(255 * level), np.uint8)


def _fixed(t: float = 0.01, **kw) -> WebcamSpec:
    """A spec with the exposure pinned at ``t`` (min = max), no compression unless asked."""
    kw.setdefault("compression_bytes", 0)
    return WebcamSpec(exposure_min_s=t, exposure_max_s=t, max_gain=1.0, **kw)


def test_noise_is_shot_plus_read_noise_and_worse_in_the_dark():
    """Linear output (gamma 1): the temporal noise in electrons is sqrt(signal + read**2) within
    10 %; the relative noise (noise / signal) of a patch at 5 % light is > 3x that at 60 %.
    (A 2,550 e- well, 10 e- per output level, so that the noise spans several levels.)"""
    t = 2550.0 / WebcamSpec().white_rate_e_per_s
    spec = _fixed(t, gamma=1.0, full_well_e=2550.0)
    cam = Webcam(spec, np.random.default_rng(1))
    per_dn = spec.full_well_e / 255.0                      # electrons per output level at gain 1
    rel = {}
    for level in (0.05, 0.6):
        frame = _uniform(level)
        e_mean = round(255 * level) / 255 * spec.white_rate_e_per_s * t
        a, b = (cam.capture(frame).astype(float)[..., 1] for _ in range(2))
        sigma_e = np.std(a - b) / math.sqrt(2) * per_dn  # the difference of two frames: temporal noise only
        expected = math.sqrt(e_mean + READ_NOISE_E ** 2 + per_dn ** 2 / 12)   # + the 8-bit step's own
        assert sigma_e == pytest.approx(expected, rel=0.10), (level, sigma_e, expected)
        rel[level] = sigma_e / e_mean
    assert rel[0.05] > 3 * rel[0.6]


def test_a_dark_patch_gets_few_grey_levels():
    """A ramp over the darkest 2 % of the full well: 10-bit ADC then 8-bit output. Linear (gamma 1)
    it spans 6 output levels (0.02 x 255); the 0.45 gamma stretches it to 0..43 but cannot add
    levels the ADC did not make: 21 (0.02 x 1023 codes + 0)."""
    e = np.linspace(0.0, 0.02 * FULL_WELL_E, 4000)
    lin = Webcam(_fixed(gamma=1.0), np.random.default_rng(0)).digitise(e, 1.0)
    gam = Webcam(_fixed(), np.random.default_rng(0)).digitise(e, 1.0)
    assert 5 <= len(np.unique(lin)) <= 7
    assert len(np.unique(gam)) == 21 and abs(int(gam.max()) - 255 * 0.02 ** 0.45) <= 1


def test_one_exposure_set_by_the_frame_mean():
    """Double the light -> half the exposure (within 2 %, away from the limits); a half-dark frame
    gets one exposure, longer than the lit frame's; a black frame hits the longest exposure and
    the AGC's top gain."""
    cam = Webcam(WebcamSpec(compression_bytes=0), np.random.default_rng(0))
    t1, g1 = cam.auto_exposure(_uniform(0.3).astype(np.float32) / 255)
    t2, g2 = cam.auto_exposure(_uniform(0.6).astype(np.float32) / 255)
    assert g1 == g2 == 1.0 and t2 == pytest.approx(t1 / 2, rel=0.02)
    half = _uniform(0.6).astype(np.float32) / 255
    half[:, : W // 2] *= 0.05
    th, _ = cam.auto_exposure(half)
    assert th > t2 * 1.3
    out = cam.capture((half * 255).astype(np.uint8))
    assert cam.last.time_s == pytest.approx(th, rel=0.03)   # (the frame was rounded to 8 bits)
    # the mean output sits at the AE target (mid-scale), within 3 levels
    assert float(np.mean(out)) == pytest.approx(255 * cam.spec.ae_target, abs=3.0)
    t0, g0 = cam.auto_exposure(np.zeros((H, W, 3), np.float32))
    assert t0 == pytest.approx(cam.spec.t_max) and g0 == pytest.approx(cam.spec.max_gain)


def test_blur_length_is_the_path_travelled_during_the_exposure():
    """A bright bar moving 12 px during the exposure: its leading edge is smeared over 12 px
    (the 10-90 % rise spans 0.8 x 12 px, within 1.5 px)."""
    img = np.zeros((H, W, 3), np.float32)
    img[40:80, 60:100] = 1.0
    out = Webcam.blur(img, [BlurPath(80.0, 60.0, 68.0, 60.0, 30.0)])   # moved +12 px in u
    row = out[60, :, 0]
    rise = np.nonzero((row > 0.1) & (row < 0.9))[0]
    right = rise[rise > 80]
    assert len(right) == pytest.approx(0.8 * 12, abs=1.5)
    assert out[60, 105, 0] == 0.0 or out[60, 100:112, 0].max() > 0.0   # smeared forward, beyond x = 100
    np.testing.assert_array_equal(Webcam.blur(img, [BlurPath(80.0, 60.0, 80.0, 60.0, 30.0)]), img)


def test_blur_turns_the_patch_about_its_centre():
    """A patch turning 0.3 rad about its centre during the exposure (no path): a bright dot 20 px
    from the centre is smeared along its arc, 6 px long, its centroid half-way back along it
    (-0.15 rad from where it is now, within 0.02 rad) and its light kept (within 2 %); the centre
    pixel does not move. The chassis pivots on a wheel in HOLD, so this is part of its blur."""
    img = np.zeros((H, W, 3), np.float32)
    cu, cv_ = 80, 60
    img[cv_ - 1:cv_ + 2, cu + 19:cu + 22] = 1.0           # a 3x3 dot 20 px right of the centre
    img[cv_ - 1:cv_ + 2, cu - 1:cu + 2] = 1.0             # and one on the centre
    out = Webcam.blur(img, [BlurPath(float(cu), float(cv_), float(cu), float(cv_), 30.0, turn_rad=0.3)])[:, :, 0]
    ring = out.copy()
    ring[cv_ - 4:cv_ + 5, cu - 4:cu + 5] = 0.0
    vv, uu = np.nonzero(ring > 1e-4)
    wts = ring[vv, uu]
    ang = math.atan2(float(np.sum(wts * (vv - cv_))), float(np.sum(wts * (uu - cu))))
    assert ang == pytest.approx(-0.15, abs=0.02)
    assert float(wts.sum()) == pytest.approx(9.0, rel=0.02)
    spread = float(np.ptp(vv[wts > 0.05]))
    assert spread == pytest.approx(20 * 0.3 + 2, abs=1.5)     # the arc plus the dot's own 3 px
    assert out[cv_, cu] == pytest.approx(1.0, abs=1e-3)                   # the centre stays put
    assert float(out[cv_ - 1:cv_ + 2, cu - 1:cu + 2].mean()) > 0.9       # (its corners turn 0.4 px)
    assert float(out[cv_ - 1:cv_ + 2, cu + 19:cu + 22].mean()) < 0.6      # the turning dot is smeared


@pytest.mark.integration
def test_run_blur_paths_match_speed_times_exposure(tmp_path):
    """The runner's blur path of a robot at 0.3 m/s over a 20 ms exposure is 0.3 x 0.02 m long
    in the marker plane (f / (Z - marker height) px per m), within 3 %."""
    from rain_twin.apps.run import ScenarioRun
    from rain_twin.hardware.camera import pinhole_intrinsics

    sc = scenario.load("clean_run")
    run = ScenarioRun(replace(sc, localization="truth"), tmp_path, render=False, progress=False)
    rid = sc.robots[0].robot_id
    m, d = run.world.model, run.world.data
    run.world.place(rid, 0.0, 0.0, 0.0)
    dof = int(m.jnt_dofadr[m.joint(names.robot_root_joint(rid)).id])
    d.qvel[dof:dof + 2] = (0.3 * math.cos(0.5), 0.3 * math.sin(0.5))
    (p,) = run.twin.sensing.blur_paths(0.02)
    f = pinhole_intrinsics(m)[0, 0]
    z = float(m.cam_pos[m.camera(names.OVERHEAD_CAMERA).id][2]) - names.MARKER_TOP_Z_M
    assert math.hypot(p.u - p.u0, p.v - p.v0) == pytest.approx(0.3 * 0.02 * f / z, rel=0.03)
    assert p.u > p.u0 and p.v < p.v0       # moving +x, +y in the world: right and up in the image


@pytest.mark.integration
def test_run_blur_paths_pivot_on_the_stopped_wheel(tmp_path):
    """HOLD at the thesis's V_HOLD: the right wheel at 0.224 m/s, the left one stopped, a yaw rate of
    1.94 rad/s on the 11.5 cm track. Over an 18.5 ms exposure the runner's blur turns the plate
    0.036 rad in the image (within 3 %), and its rigid map leaves the stopped wheel's image
    where it is (within 0.05 px) while the opposite rim, 6 cm beyond the right wheel, moves at
    1.94 x 0.175 = 0.34 m/s, faster than the cruise speed (within 10 %). The old centre-only path
    gave every point of the plate the centre's 0.11 m/s."""
    from rain_twin.apps.run import ScenarioRun
    from rain_twin.hardware.camera import project_world

    sc = scenario.load("clean_run")
    run = ScenarioRun(replace(sc, localization="truth"), tmp_path, render=False, progress=False)
    rid = sc.robots[0].robot_id
    m, d = run.world.model, run.world.data
    x, y, th, half_track, wz, t = 0.1, 0.05, 0.7, 0.0575, 0.224 / 0.115, 0.0185
    run.world.place(rid, x, y, th)
    dof = int(m.jnt_dofadr[m.joint(names.robot_root_joint(rid)).id])
    # pivot on the left wheel (body +y): the centre moves forward at wz * half_track
    d.qvel[dof:dof + 2] = (wz * half_track * math.cos(th), wz * half_track * math.sin(th))
    d.qvel[dof + 5] = wz
    (p,) = run.twin.sensing.blur_paths(t)
    assert abs(p.turn_rad) == pytest.approx(wz * t, rel=0.03)
    z = names.MARKER_TOP_Z_M

    def then_and_now(lateral_m):
        """Image px of a marker-plane point ``lateral_m`` left of the centre, now and when the exposure opened."""
        now = np.array(project_world(m, d, [x - lateral_m * math.sin(th), y + lateral_m * math.cos(th), z]))
        return now, p.at(0.0) @ np.append(now, 1.0)

    now, then = then_and_now(half_track)
    assert float(np.hypot(*(now - then))) < 0.05
    now, then = then_and_now(-(half_track + 0.06))
    px_per_m = math.hypot(p.u - p.u0, p.v - p.v0) / (wz * half_track * t)
    assert float(np.hypot(*(now - then))) == pytest.approx(wz * (2 * half_track + 0.06) * t * px_per_m, rel=0.10)


def test_same_seed_same_frames_and_another_seed_other_frames():
    frame = np.random.default_rng(3).integers(0, 255, (H, W, 3), dtype=np.uint8)
    a = Webcam(WebcamSpec(), np.random.default_rng(7))
    b = Webcam(WebcamSpec(), np.random.default_rng(7))
    c = Webcam(WebcamSpec(), np.random.default_rng(8))
    for _ in range(3):
        fa, fb, fc = a.capture(frame), b.capture(frame), c.capture(frame)
        np.testing.assert_array_equal(fa, fb)
        assert np.any(fa != fc)


def _capture_in_line(cam: Webcam, rng: np.random.Generator, frame: np.ndarray, paths=None) -> np.ndarray:
    """The chain written out plainly, drawing its noise in line: what Webcam.capture must equal."""
    s = cam.spec
    radiance = frame.astype(np.float32) * (1.0 / 255.0)
    t, gain = cam.auto_exposure(radiance)
    if paths is not None:
        radiance = Webcam.blur(radiance, paths)
    electrons = radiance * np.float32(s.white_rate_e_per_s * t)
    sigma = np.sqrt(electrons + np.float32(s.read_noise_e ** 2))
    electrons += sigma * rng.standard_normal(electrons.shape, dtype=np.float32)
    e = np.clip(electrons, 0.0, s.full_well_e)
    levels = 2 ** s.adc_bits - 1
    codes = np.minimum(np.rint(e * np.float32(gain * levels / s.full_well_e)), levels).astype(np.int32)
    return cam._gamma_lut[codes]


def test_capture_equals_the_chain_drawn_in_line_frame_after_frame():
    """The in-place chain and the noise drawn a frame ahead in a thread give, frame after frame,
    the bytes of the plain chain drawing in line from the same seed -- also when the frame size
    changes between frames (the draws are one stream, however they are split)."""
    rng = np.random.default_rng(7)
    frames = [(rng.random((H, W, 3)) * 255).astype(np.uint8) for _ in range(3)]
    frames.append((rng.random((H // 2, W, 3)) * 255).astype(np.uint8))
    frames.append(frames[0])
    cam = Webcam(WebcamSpec(compression_bytes=0), np.random.default_rng(3))
    ref = Webcam(WebcamSpec(compression_bytes=0), np.random.default_rng(0))
    ref_rng = np.random.default_rng(3)
    path = [BlurPath(80.0, 60.0, 70.0, 55.0, 12.0, 0.2)]
    for k, f in enumerate(frames):
        paths = path if k % 2 else None
        got = cam.capture(f, (lambda t: paths) if paths else None)
        assert np.array_equal(got, _capture_in_line(ref, ref_rng, f, paths)), k


def test_compression_keeps_each_frame_within_the_usb_budget():
    """pwc's VGA medium compression at 10 fps: 776 B per 1 ms USB frame -> 77,600 B per frame.
    A noisy frame that would need more is squeezed into it by lowering the JPEG quality."""
    assert pwc_frame_budget_bytes(10.0) == 77_600
    assert pwc_frame_budget_bytes(15.0) == 63_800 and pwc_frame_budget_bytes(4.0) == 118_400
    frame = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    cam = Webcam(WebcamSpec(compression_bytes=40_000), np.random.default_rng(0))
    for _ in range(3):
        cam.capture(frame)
        assert cam.last.jpeg_bytes <= 40_000 and cam.last.jpeg_quality < 75


def test_camera_table_parses_and_rejects_bad_values():
    base = {"name": "x", "seed": 1, "duration_s": 1.0,
            "robots": [{"id": 1, "start": [0.0, 0.0, 0.0], "goal": [0.3, 0.0]}]}
    sc = scenario.parse(base, "t.toml")
    assert sc.camera.model == "webcam" and sc.camera.motion_blur
    sc = scenario.parse({**base, "camera": {"model": "ideal", "read_noise_e": 10, "compression_bytes": 0}}, "t.toml")
    assert sc.camera.model == "ideal" and sc.camera.read_noise_e == 10.0 and sc.camera.compression_bytes == 0
    for bad, key in (({"modle": "webcam"}, "camera.modle"), ({"model": "hd"}, "camera.model"),
                     ({"gamma": 3.0}, "camera.gamma"), ({"compression_bytes": 5}, "camera.compression_bytes"),
                     ({"exposure_min_s": 0.05, "exposure_max_s": 0.01}, "camera.exposure_min_s")):
        with pytest.raises(UserError, match=key.replace(".", r"\.")):
            scenario.parse({**base, "camera": bad}, "t.toml")


@pytest.mark.system
@pytest.mark.render
def test_lost_localization_shadow_cuts_the_recognitions_where_the_robot_drives(tmp_path):
    """lost_localization, seed 1, the first 5 s (start to just past the goal): frames whose marker
    lies inside the goal's shadow are recognised <= 20 % of the time, lit frames >= 90 %.
    The failures come from the images: the scenario has no scripted dropout."""
    from rain_twin.analysis import read_log
    from rain_twin.apps.run import run_scenario

    sc = scenario.load("lost_localization")
    assert sc.localization_dropout == 0.0 and sc.camera.model == "webcam"
    res = run_scenario(replace(sc, seed=1, duration_s=5.0), tmp_path / "run", render=True, progress=False)
    log = read_log(res.mcap)
    rid = sc.robots[0].robot_id
    tf = np.asarray(log.image_t)
    x, y, _ = log.poses[rid].at(tf)
    fixed = np.array([np.any(np.abs(log.fixes.t - t) < 1e-6) for t in tf])
    patch = sc.shadows[0]
    r = np.hypot(x - patch.center[0], y - patch.center[1])
    dark = r < patch.radius - names.MARKER_SIZE_M / 2            # the whole plate in the shadow
    lit = np.ones_like(dark)
    for p in sc.shadows:
        lit &= np.hypot(x - p.center[0], y - p.center[1]) > p.radius + names.MARKER_SIZE_M / 2
    assert dark.sum() >= 5 and lit.sum() >= 20
    assert fixed[dark].mean() <= 0.20, fixed[dark].mean()
    assert fixed[lit].mean() >= 0.90, fixed[lit].mean()


@pytest.mark.integration
@pytest.mark.render
def test_in_the_goal_shadow_a_standing_marker_is_seen_and_a_moving_one_is_not(tmp_path):
    """lost_localization's goal shadow, 16 headings at the goal: the webcam frame of a standing
    robot is recognised (>= 12/16), of one at the cruise speed 0.3 m/s (§6.1) not (<= 3/16),
    and on the lit floor both are (16/16). The clean render, for contrast, loses the standing
    marker too (<= 3/16). Prints the table of docs/design/vision.md with ``-s``."""
    from rain_twin.vision import markers as mk
    from rain_twin.vision.recognizer import SiftRecognizer
    from rain_twin.world.assembly import RobotSpec, compile_world
    from rain_twin.engine.calib_scene import calibrate
    from rain_twin.hardware.camera import OverheadCamera, pinhole_intrinsics, project_world
    from rain_twin.world.lighting import add_shadow_patches

    sc = scenario.load("lost_localization")
    calib = calibrate(tmp_path / "calib.yaml", seed=0).calibration
    png = mk.write_marker_png(1, tmp_path, kind="sift")
    patches = [(p.center, p.radius) for p in sc.shadows]
    world = compile_world([RobotSpec(1, 0.0, 0.0, 0.0, png)],
                          decorate=lambda r: add_shadow_patches(r, patches, sc.shadow_level))
    sift = SiftRecognizer({1: mk.marker_views(1)}, calib)
    px_per_m = pinhole_intrinsics(world.model)[0, 0] / (2.0 - names.MARKER_TOP_Z_M)
    n = 16
    found: dict[tuple[str, str], int] = {}
    with OverheadCamera(world.model) as cam:
        for where, (x0, y0) in (("goal", sc.robots[0].goal), ("lit", (-0.4, -0.15))):
            for speed in (0.0, 0.3):
                webcam = Webcam(WebcamSpec(frame_rate_hz=sc.camera_hz), np.random.default_rng(1))
                clean = seen = 0
                for k in range(n):
                    th = 2 * math.pi * k / n
                    x, y = x0 + 0.004 * (k % 4), y0 + 0.004 * (k // 4)
                    world.place(1, x, y, th)
                    frame = cam.render(world.data)
                    clean += bool(sift.detect(frame))
                    u, v = project_world(world.model, world.data, [x, y, names.MARKER_TOP_Z_M])

                    def paths(t, u=u, v=v, th=th, speed=speed):
                        d = speed * t * px_per_m
                        return [BlurPath(u, v, u - d * math.cos(th), v + d * math.sin(th), 33.0)]
                    seen += bool(sift.detect(webcam.capture(frame, paths)))
                found[(where, "clean")] = clean
                found[(where, f"{speed}")] = seen
                print(f"{where}: clean {clean}/{n}, webcam at {speed} m/s {seen}/{n} "
                      f"(exposure {webcam.last.time_s * 1e3:.1f} ms)")
    assert found[("goal", "0.0")] >= 12 and found[("goal", "0.3")] <= 3
    assert found[("lit", "0.0")] == n and found[("lit", "0.3")] == n
    assert found[("goal", "clean")] <= 3
