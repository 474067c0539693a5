"""The webcam model (hardware/webcam.py): its statistics, its exposure, its blur, its determinism,
its [camera] table, and what it does to lost_localization's recognitions."""

from __future__ import annotations

import math
import threading
from dataclasses import replace
from typing import Callable, Sequence

import cv2
import numpy as np
import pytest

from rain_twin.core import names

from rain_twin.scenario import schema as scenario
from rain_twin.core.errors import UserError
from rain_twin.hardware.webcam import (FULL_WELL_E, JPEG_QUALITY_START, JPEG_QUALITY_STEP, READ_NOISE_E,
                                    BlurPath, Exposure, Webcam, WebcamSpec, pwc_frame_budget_bytes)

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


def _capture_in_line(cam: Webcam, frame: np.ndarray, paths=None) -> np.ndarray:
    """The chain written out plainly, drawing its noise in line on this thread's OpenCV
    generator (seeded by the caller): what Webcam.capture must equal."""
    s = cam.spec
    radiance = frame.astype(np.float32) * (1.0 / 255.0)
    t, gain = cam.auto_exposure(radiance)
    if paths is not None:
        radiance = Webcam.blur(radiance, paths)
    electrons = radiance * np.float32(s.white_rate_e_per_s * t)
    sigma = np.sqrt(electrons + np.float32(s.read_noise_e ** 2))
    noise = np.empty(electrons.size, np.float32)
    cv2.randn(noise, 0.0, 1.0)
    electrons += sigma * noise.reshape(electrons.shape)
    e = np.clip(electrons, 0.0, s.full_well_e)
    levels = 2 ** s.adc_bits - 1
    codes = np.minimum(np.rint(e * np.float32(gain * levels / s.full_well_e)), levels).astype(np.int32)
    return cam._gamma_lut[codes]


def test_capture_equals_the_chain_drawn_in_line_frame_after_frame():
    """The in-place chain and the noise drawn a frame ahead on the camera's thread give, frame
    after frame, the bytes of the plain chain drawing in line from the same seed -- also when
    the frame size changes between frames (the draws are one stream, however they are split),
    and whatever another camera and this thread's own OpenCV generator do in between."""
    rng = np.random.default_rng(7)
    frames = [(rng.random((H, W, 3)) * 255).astype(np.uint8) for _ in range(3)]
    frames.append((rng.random((H // 2, W, 3)) * 255).astype(np.uint8))
    frames.append(frames[0])
    cam = Webcam(WebcamSpec(compression_bytes=0), np.random.default_rng(3))
    other = Webcam(WebcamSpec(compression_bytes=0), np.random.default_rng(4))
    ref = Webcam(WebcamSpec(compression_bytes=0), np.random.default_rng(0))
    seed = int(np.random.default_rng(3).integers(0, 2 ** 31))     # what NoiseAhead draws from its rng
    path = [BlurPath(80.0, 60.0, 70.0, 55.0, 12.0, 0.2)]
    expected = []
    cv2.setRNGSeed(seed)
    for k, f in enumerate(frames):
        expected.append(_capture_in_line(ref, f, path if k % 2 else None))
    for k, f in enumerate(frames):
        paths = path if k % 2 else None
        cv2.setRNGSeed(99)                                       # this thread's generator: not the camera's
        cv2.randn(np.empty(1000, np.float32), 0.0, 1.0)
        other.capture(f)
        got = cam.capture(f, (lambda t: paths) if paths else None)
        assert np.array_equal(got, expected[k]), k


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


# --- the reference chain ---------------------------------------------------------------------------
# The chain as it was before its steps became OpenCV calls (numpy float32 normals drawn a frame
# ahead in a thread, auto-exposure by 30 bisection steps, numpy passes, np.take on the gamma
# table). The tests after it hold the chain to this one statistically on the same scenes:
# the noise streams differ, so the frames differ in their bits, and every tolerance is the
# sampling error of the two estimates (4 sigma of their difference, sigma from the samples) or,
# where both are deterministic, the float32 rounding of the reference.

class RefNoiseAhead:
    """The webcam's standard-normal draws, one frame ahead in a worker thread.

    :meth:`take` returns the next ``n`` values of ``rng``'s float32 standard-normal stream,
    exactly as ``rng.standard_normal(shape, dtype=np.float32)`` would (the stream does not
    depend on how its draws are split into calls), then starts drawing as many again in a
    thread: numpy fills the array without the GIL, so the next frame's 0.9 M draws (~8 ms)
    overlap the physics and firmware between frames. Only this object touches ``rng``, and
    only after the pending draw has finished, so the values are those of drawing in line.
    """

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self._carry = np.empty(0, np.float32)          # drawn, not yet handed out
        self._thread: threading.Thread | None = None
        self._ahead: list[np.ndarray] = []

    def _drawn(self) -> np.ndarray:
        if self._thread is not None:
            self._thread.join()
            self._thread = None
            self._carry = (self._ahead.pop() if not len(self._carry)
                           else np.concatenate([self._carry, self._ahead.pop()]))
        return self._carry

    def take(self, shape: tuple[int, ...]) -> np.ndarray:
        n = math.prod(shape)
        have = self._drawn()
        if len(have) < n:
            more = self.rng.standard_normal(n - len(have), dtype=np.float32)
            have = more if not len(have) else np.concatenate([have, more])
        out, self._carry = have[:n], have[n:]
        self._thread = threading.Thread(target=lambda: self._ahead.append(
            self.rng.standard_normal(n, dtype=np.float32)), name="webcam-noise", daemon=True)
        self._thread.start()
        return out.reshape(shape)


class RefWebcam:
    """The reference chain: hardware/webcam.py's Webcam as it was with numpy's noise, a bisected
    auto-exposure and numpy's passes, kept verbatim as the yardstick of the tests below."""

    def __init__(self, spec: WebcamSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        self.noise = RefNoiseAhead(rng)
        self.quality = JPEG_QUALITY_START
        self.last: Exposure | None = None
        levels = 2 ** spec.adc_bits
        codes = np.arange(levels) / (levels - 1)
        self._gamma_lut = np.round(255.0 * codes ** spec.gamma).astype(np.uint8)

    # --- 1. auto-exposure ---------------------------------------------------------------------------
    def auto_exposure(self, radiance: np.ndarray) -> tuple[float, float]:
        """(exposure s, gain) that put the frame's mean gamma-encoded output at ``ae_target``.

        Solved on a 1/8-scale copy without noise: the mean output grows monotonically with
        the product exposure x gain, so bisection on its logarithm finds it. The exposure takes
        it first; only past the longest exposure does the gain rise.
        """
        s = self.spec
        small = cv2.resize(radiance, (radiance.shape[1] // 8, radiance.shape[0] // 8), interpolation=cv2.INTER_AREA)
        lum = small @ np.array([0.299, 0.587, 0.114], np.float32) if small.ndim == 3 else small

        def mean_out(eg: float) -> float:
            return float(np.mean(np.minimum(lum * s.white_rate_e_per_s * eg / s.full_well_e, 1.0) ** s.gamma))

        lo, hi = s.t_min * 1.0, s.t_max * s.max_gain
        if mean_out(hi) <= s.ae_target:
            eg = hi
        elif mean_out(lo) >= s.ae_target:
            eg = lo
        else:
            a, b = math.log(lo), math.log(hi)
            for _ in range(30):
                m = 0.5 * (a + b)
                a, b = (m, b) if mean_out(math.exp(m)) < s.ae_target else (a, m)
            eg = math.exp(0.5 * (a + b))
        t = min(max(eg, s.t_min), s.t_max)
        return t, max(1.0, eg / t)

    # --- 2. motion blur --------------------------------------------------------------------------------
    @staticmethod
    def blur(radiance: np.ndarray, paths: Sequence[BlurPath]) -> np.ndarray:
        """Average each path's patch over its rigid positions during the exposure (a box in time).

        At the fraction ``f`` of the exposure (0: it opens, 1: now) the patch stands turned back by
        ``(1 - f) * turn_rad`` about its centre, and its centre back by ``(1 - f) * (u - u0, v - v0)``.
        The whole patch moves, floor included: the floor under a marker is uniform, so this
        only smears a shadow edge that happens to lie within the patch by the same few pixels.
        """
        out = radiance
        h, w = radiance.shape[:2]
        for p in paths:
            du, dv = p.u - p.u0, p.v - p.v0
            length = math.hypot(du, dv)
            arc = abs(p.turn_rad) * p.radius_px          # the turn's path at the patch's rim
            if max(length, arc) < 0.25:
                continue
            r = int(math.ceil(p.radius_px + length)) + 2                     # the square written back
            big = int(math.ceil(r * math.sqrt(2.0) + length)) + 2           # ... and every pixel it samples
            bx0, bx1 = max(0, int(p.u) - big), min(w, int(p.u) + big + 1)
            by0, by1 = max(0, int(p.v) - big), min(h, int(p.v) + big + 1)
            x0, x1 = max(0, int(p.u) - r), min(w, int(p.u) + r + 1)
            y0, y1 = max(0, int(p.v) - r), min(h, int(p.v) + r + 1)
            if x1 - x0 < 3 or y1 - y0 < 3:
                continue
            if out is radiance:
                out = radiance.copy()
            patch = radiance[by0:by1, bx0:bx1]
            n = max(2, int(math.ceil(length + arc)) + 1)   # sub-positions no more than 1 px apart
            acc = np.zeros_like(patch)
            for k in range(n):
                m = p.at(k / (n - 1))                    # 0: exposure opens (u0, v0) .. 1: now (u, v)
                m[:, 2] += m[:, :2] @ (bx0, by0) - (bx0, by0)      # in the patch's own pixels
                acc += cv2.warpAffine(patch, m.astype(np.float32), (bx1 - bx0, by1 - by0),
                                      flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            acc /= n
            out[y0:y1, x0:x1] = acc[y0 - by0:y1 - by0, x0 - bx0:x1 - bx0]
        return out

    # --- the chain --------------------------------------------------------------------------------------
    def capture(self, frame: np.ndarray,
                paths_for: Callable[[float], Sequence[BlurPath]] | None = None) -> np.ndarray:
        """The webcam's 8-bit RGB frame of the rendered ``frame`` (HxWx3 uint8, linear radiance).

        ``paths_for(exposure_s)`` gives the moving markers' :class:`BlurPath` for an exposure
        of that length (the runner knows the robots' velocities); None: nothing moves.
        """
        s = self.spec
        radiance = np.multiply(frame, np.float32(1.0 / 255.0), dtype=np.float32)
        t, gain = self.auto_exposure(radiance)
        if s.motion_blur and paths_for is not None:
            radiance = self.blur(radiance, paths_for(t))
        # in place from here: each step is the expression it replaces, element for element
        electrons = np.multiply(radiance, np.float32(s.white_rate_e_per_s * t), out=radiance)
        sigma = np.add(electrons, np.float32(s.read_noise_e ** 2))
        np.sqrt(sigma, out=sigma)
        noise = self.noise.take(electrons.shape)
        electrons += np.multiply(sigma, noise, out=noise)
        out = self.digitise(electrons, gain, in_place=True)
        quality = size = None
        if s.budget_bytes:
            out, quality, size = self._compress(out)
        self.last = Exposure(t, gain, quality, size)
        return out

    def digitise(self, electrons: np.ndarray, gain: float, *, in_place: bool = False) -> np.ndarray:
        """Electrons -> 8-bit output: clip at the full well, gain, the 10-bit ADC, the gamma table.
        ``in_place``: ``electrons`` (float32) may be overwritten."""
        s = self.spec
        # float32 bounds and clip for the ADC's ceiling (e >= 0 here, so clip(e, 0, levels) is
        # minimum(e, levels)): numpy's minimum and a Python-float bound cost 3x more on 0.9 M values
        e = np.clip(electrons, np.float32(0.0), np.float32(s.full_well_e), out=electrons if in_place else None)
        levels = 2 ** s.adc_bits - 1
        np.multiply(e, np.float32(gain * levels / s.full_well_e), out=e)
        np.rint(e, out=e)
        np.clip(e, np.float32(0.0), np.float32(levels), out=e)
        # codes are whole numbers in 0..levels: uint16 holds them exactly, and mode="clip" skips
        # the bounds check that cannot fail
        codes = e.astype(np.uint16 if levels < 2 ** 16 else np.intp)
        return np.take(self._gamma_lut, codes, mode="clip")

    def _compress(self, rgb: np.ndarray) -> tuple[np.ndarray, int, int]:
        """JPEG at the highest quality (in steps of 5) that the frame budget allows, as a rate
        controller would: step down until it fits, step up next frame if it fits with room."""
        budget = self.spec.budget_bytes
        bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        q = self.quality
        while True:
            ok, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, q])
            if len(jpg) <= budget or q <= JPEG_QUALITY_STEP:
                break
            q -= JPEG_QUALITY_STEP
        self.quality = min(95, q + JPEG_QUALITY_STEP) if len(jpg) < 0.8 * budget else q
        dec = cv2.imdecode(jpg, cv2.IMREAD_COLOR)
        return cv2.cvtColor(dec, cv2.COLOR_BGR2RGB), q, int(len(jpg))


# --- the chain against the reference, on the same scenes ----------------------------------------------
Z = 4.0          # tolerances: 4 sigma of the difference of the two estimates
# The reference's exposure is the root of a float32 mean over 4,800 pixels: each power is
# within 1 ulp (6e-8) and the pairwise sum within log2(4800) ulp ~ 8e-7 of the exact mean; at
# gamma 0.45 the root moves by that over 0.45, 1.8e-6, and the bisection's last bracket adds
# 1e-8. Allowed: 1e-5, five times that.
AE_REL = 1e-5


def _both(frame: np.ndarray, spec: WebcamSpec, n: int, paths=None) -> tuple[list, list, list, list]:
    """``n`` frames of ``frame`` through the reference and the chain (independent seeds):
    (reference frames, chain frames, reference exposures, chain exposures)."""
    ref, new = RefWebcam(spec, np.random.default_rng(11)), Webcam(spec, np.random.default_rng(12))
    pf = (lambda t: paths) if paths else None
    a, b, ea, eb = [], [], [], []
    for _ in range(n):
        a.append(ref.capture(frame, pf).astype(np.float64))
        ea.append(ref.last)
        b.append(new.capture(frame, pf).astype(np.float64))
        eb.append(new.last)
    return a, b, ea, eb


def _same_mean(x: np.ndarray, y: np.ndarray, what) -> None:
    """The means of two samples agree within Z standard errors of their difference."""
    se = math.sqrt(x.var(ddof=1) / x.size + y.var(ddof=1) / y.size)
    assert abs(x.mean() - y.mean()) <= Z * se, (what, x.mean(), y.mean(), se)


def _same_variance(x: np.ndarray, y: np.ndarray, what) -> None:
    """The variances of two samples agree within Z standard errors (var(s^2) = (m4 - s^4) / n)."""
    def est(v):
        d = v - v.mean()
        s2 = float(np.mean(d ** 2))
        return s2, (float(np.mean(d ** 4)) - s2 ** 2) / v.size
    (sx, vx), (sy, vy) = est(x), est(y)
    assert abs(sx - sy) <= Z * math.sqrt(vx + vy), (what, sx, sy, math.sqrt(vx + vy))


def _same_exposures(ea: list[Exposure], eb: list[Exposure]) -> None:
    for a, b in zip(ea, eb):
        assert b.time_s == pytest.approx(a.time_s, rel=AE_REL) and b.gain == pytest.approx(a.gain, rel=AE_REL)


GREYS = (0.02, 0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 0.95)


def test_noise_per_grey_level_matches_the_reference():
    """Eight grey bands in one frame (one exposure for all, by the auto-exposure), 3 frames of
    each chain, no compression: per band, the mean and the variance of the 8-bit output (the
    noise through the ADC and gamma), and the correlation of horizontal neighbours and of
    the R and G values of one pixel (independent draws: both 0) agree with the reference's
    within 4 sigma of the difference. 28,800 values per band and chain."""
    rows = 30
    frame = np.concatenate([np.full((rows, 320, 3), round(255 * g), np.uint8) for g in GREYS])
    a, b, ea, eb = _both(frame, WebcamSpec(compression_bytes=0), 3)
    _same_exposures(ea, eb)
    for k, g in enumerate(GREYS):
        x = np.stack([f[k * rows:(k + 1) * rows] for f in a])
        y = np.stack([f[k * rows:(k + 1) * rows] for f in b])
        _same_mean(x.ravel(), y.ravel(), g)
        _same_variance(x.ravel(), y.ravel(), g)
        if x.var() == 0.0:                   # saturated in both: no noise to correlate
            assert y.var() == 0.0, g
            continue
        for pair in ((lambda v: (v[:, :, :-1], v[:, :, 1:])), (lambda v: (v[..., 0], v[..., 1]))):
            rx = np.corrcoef(*(p.ravel() for p in pair(x - x.mean())))[0, 1]
            ry = np.corrcoef(*(p.ravel() for p in pair(y - y.mean())))[0, 1]
            n = pair(x)[0].size
            assert abs(rx - ry) <= Z * math.sqrt(2.0 / n), (g, rx, ry)


def test_gamma_curve_matches_the_reference():
    """A ramp over every rendered level (one column each, 64 rows, 2 frames): the mean output
    against the radiance, in 32 bins of 8 levels, agrees with the reference's within 4 sigma
    in every bin (each bin's error from its columns' variances), and so does the exposure."""
    ramp = np.repeat(np.arange(256, dtype=np.uint8)[None, :, None], 64, axis=0).repeat(3, axis=2)
    a, b, ea, eb = _both(ramp, WebcamSpec(compression_bytes=0), 2)
    _same_exposures(ea, eb)

    def curve(frames):
        v = np.stack(frames).transpose(2, 0, 1, 3).reshape(256, -1)      # column (level) x samples
        m, var = v.mean(axis=1).reshape(32, 8), (v.var(axis=1, ddof=1) / v.shape[1]).reshape(32, 8)
        return m.mean(axis=1), var.sum(axis=1) / 64
    (ma, va), (mb, vb) = curve(a), curve(b)
    assert np.all(np.abs(ma - mb) <= Z * np.sqrt(va + vb)), np.abs(ma - mb) / np.sqrt(va + vb)
    assert ma[-1] - ma[0] > 150          # the ramp spans the output (the curve is not flat)


def _lab_like(h: int, w: int, seed: int = 0) -> np.ndarray:
    """A rendered-like frame: grey floor under a light falling off to the corners, a shadow
    disc, a red plate and a 6 x 6 black-and-white marker on it."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:h, 0:w]
    r2 = ((u - w / 2) / w) ** 2 + ((v - h / 2) / h) ** 2
    img = np.repeat((0.55 * (1.0 - 0.6 * r2))[..., None], 3, axis=2)
    img[(u - 0.75 * w) ** 2 + (v - 0.3 * h) ** 2 < (0.12 * h) ** 2] *= 0.3
    plate = (u - 0.4 * w) ** 2 + (v - 0.55 * h) ** 2 < (0.16 * h) ** 2
    img[plate] = (0.7, 0.2, 0.2)
    cell = max(2, h // 40)
    side = 6 * cell
    u0, v0 = int(0.4 * w) - side // 2, int(0.55 * h) - side // 2
    cells = np.kron(rng.integers(0, 2, (6, 6)), np.ones((cell, cell)))
    img[v0:v0 + side, u0:u0 + side] = (0.05 + 0.85 * cells)[..., None]
    return np.round(255 * img).astype(np.uint8)


def test_exposure_and_gain_match_the_reference():
    """The chosen exposure and gain, on frames from black (the top gain) through dim (gain
    above 1) to white, a half-dark frame, the rendered-like frame, a noise frame, and a light
    so bright that the shortest exposure is reached: within AE_REL (1e-5, the reference's
    float32 rounding) of the reference's."""
    frames = [_uniform(g) for g in (0.0, 0.001, 0.01, 0.05, 0.3, 0.6, 1.0)]
    half = _uniform(0.6)
    half[:, : W // 2] = round(255 * 0.03)
    frames += [half, _lab_like(H, W), np.random.default_rng(5).integers(0, 255, (H, W, 3), dtype=np.uint8)]
    for spec in (WebcamSpec(compression_bytes=0), WebcamSpec(compression_bytes=0, white_rate_e_per_s=1e10)):
        ref, new = RefWebcam(spec, np.random.default_rng(0)), Webcam(spec, np.random.default_rng(0))
        for f in frames:
            r = f.astype(np.float32) / 255
            (ta, ga), (tb, gb) = ref.auto_exposure(r), new.auto_exposure(r)
            assert tb == pytest.approx(ta, rel=AE_REL) and gb == pytest.approx(ga, rel=AE_REL), (ta, ga, tb, gb)
    t, _ = Webcam(spec, np.random.default_rng(0)).auto_exposure(_uniform(0.6).astype(np.float32) / 255)
    assert t == spec.t_min                  # the bright light did reach the shortest exposure


def _rise(profile: np.ndarray, lo: float, hi: float) -> tuple[float, float]:
    """Where a falling profile (the bar's leading edge, left to right) crosses ``hi`` and then
    ``lo``, by linear interpolation, and its slope there (per px)."""
    out = []
    for level in (hi, lo):
        i = int(np.nonzero(profile < level)[0][0])
        f = (profile[i - 1] - level) / (profile[i - 1] - profile[i])
        out.append((i - 1 + f, abs(profile[i - 1] - profile[i])))
    return out[1][0] - out[0][0], out


def test_blur_smear_matches_the_reference():
    """A bright square moving 12 px in u during the exposure, 4 frames of each chain, the
    exposure pinned so that the square sits at mid-scale (the auto-exposure would saturate a
    small bright square on black), no compression: the smear of its leading edge (90 % to 10 %
    of its output step, in the mean over the square's rows) is as long as the reference's
    within 4 sigma, each crossing's sigma its profile's error over its slope."""
    img = np.zeros((H, W, 3), np.uint8)
    img[40:80, 40:100] = 230
    path = [BlurPath(80.0, 60.0, 68.0, 60.0, 45.0)]
    spec = _fixed(0.5 * FULL_WELL_E / (WebcamSpec().white_rate_e_per_s * 230 / 255))
    a, b, ea, eb = _both(img, spec, 4, paths=path)
    _same_exposures(ea, eb)

    def profile(frames):
        v = np.stack(frames)[:, 45:75, 60:125, :].transpose(2, 0, 1, 3).reshape(65, -1)
        top, bottom = v[:10].mean(), v[-10:].mean()
        se = v.std(axis=1, ddof=1) / math.sqrt(v.shape[1])
        return (v.mean(axis=1) - bottom) / (top - bottom), se / (top - bottom)
    (pa, sa), (pb, sb) = profile(a), profile(b)
    la, xa = _rise(pa, 0.1, 0.9)
    lb, xb = _rise(pb, 0.1, 0.9)
    # each crossing interpolates two columns: its position's error is theirs over the slope
    tol = sum(Z * math.sqrt(sa[int(x)] ** 2 + sb[int(x)] ** 2 + sa[int(x) + 1] ** 2 + sb[int(x) + 1] ** 2) / s
              for x, s in xa)
    assert 8.0 < la < 11.0           # 0.45 gamma: 90 % .. 10 % of the output is 79 % .. 0.6 % of 12 px
    assert abs(la - lb) <= tol, (la, lb, tol)
    print(f"smear {la:.3f} vs {lb:.3f} px, tolerance {tol:.3f}")


def _psnr(x: np.ndarray, clean: np.ndarray) -> float:
    return 10 * math.log10(255.0 ** 2 / float(np.mean((x - clean) ** 2)))


def _jpeg_against_reference(frame: np.ndarray, spec: WebcamSpec, n: int) -> None:
    """JPEG bytes and PSNR against the noiseless image (the reference's digitise of the
    expected electrons) of ``n`` frames of each chain: the means agree within 4 sigma (sigma
    from the frame-to-frame spread), the qualities within one step."""
    a, b, ea, eb = _both(frame, spec, n)
    _same_exposures(ea, eb)
    ref = RefWebcam(spec, np.random.default_rng(0))
    radiance = frame.astype(np.float32) / 255
    clean = ref.digitise(radiance * np.float32(spec.white_rate_e_per_s * ea[0].time_s), ea[0].gain).astype(np.float64)
    _same_mean(np.array([e.jpeg_bytes for e in ea], float), np.array([e.jpeg_bytes for e in eb], float), "bytes")
    _same_mean(np.array([_psnr(x, clean) for x in a]), np.array([_psnr(x, clean) for x in b]), "psnr")
    qa, qb = np.array([e.jpeg_quality for e in ea]), np.array([e.jpeg_quality for e in eb])
    assert np.all(np.abs(qa - qb) <= JPEG_QUALITY_STEP), (qa, qb)
    assert all(e.jpeg_bytes <= spec.budget_bytes for e in eb)


@pytest.mark.parametrize("budget", [None, 9_000])
def test_jpeg_size_and_error_match_the_reference(budget):
    """The rendered-like frame at 240 x 320, 12 frames of each chain: at the pwc budget scaled
    to the frame (top quality, one encode a frame), and at a budget tight enough that the rate
    controller steps down (9 kB: quality ~55-70)."""
    frame = _lab_like(240, 320)
    spec = WebcamSpec(compression_bytes=budget if budget else pwc_frame_budget_bytes(10.0) // 4)
    _jpeg_against_reference(frame, spec, 12)


@pytest.mark.integration
@pytest.mark.render
def test_a_rendered_frame_matches_the_reference(tmp_path):
    """A real render (the lab, one robot with its marker, 640 x 480) at the pwc budget, 8 frames
    of each chain: exposure within AE_REL, JPEG bytes and PSNR within 4 sigma."""
    from rain_twin.vision import markers as mk
    from rain_twin.world.assembly import RobotSpec, compile_world
    from rain_twin.hardware.camera import OverheadCamera

    world = compile_world([RobotSpec(1, 0.1, -0.05, 0.6, mk.write_marker_png(1, tmp_path, kind="sift"))])
    with OverheadCamera(world.model) as cam:
        frame = cam.render(world.data)
    _jpeg_against_reference(frame, WebcamSpec(), 8)
