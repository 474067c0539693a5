"""The thesis's webcam as a sensor: what a 2007 USB webcam does to the rendered scene.

The thesis's camera is a Logitech WebCam Orbit at 640x480 (§5.2, §6.1). Linux's ``pwc``
driver knows it as USB 046d:08b5, "type 740, CCD sensor" (drivers/media/usb/pwc/pwc-if.c),
on the Philips SAA8116 bridge; the SAA8116 VGA CCD webcams of its time (ToUCam, Vesta,
QuickCam 3000/4000 Pro) carry Sony's ICX098BQ, a 1/4" 640x480 interline CCD with 5.6 um
pixels. Sony's CCD sheets give no electron figures, so the figures in electrons come from
the two 1/4" VGA 5.6 um sensors of 2004-2005 whose sheets give them (OV7648, MT9V011).
docs/design/vision.md "The webcam" derives every constant below.

The render is taken as the scene's linear radiance (MuJoCo's fixed-function lighting is
linear in the lights, with no display gamma), value 1.0 = a white reflector under the
lab's full light. :meth:`Webcam.capture` then does, in this order, what the camera does:

1. **one exposure for the whole frame**, set by auto-exposure from the frame's mean
   brightness (OV7620: "the computation in the electronic exposure control is based on
   the brightness of the full image"), between one row time and one frame period; past the
   longest exposure the analog gain rises, up to the AGC's 24 dB;
2. **motion blur**: each moving robot's marker patch is averaged over the rigid positions it
   took during the exposure -- its centre's image path and its turn about that centre (the
   caller gives both);
3. **shot noise and read noise** in electrons (Gaussian with variance ``signal + read**2``,
   the Poisson limit at these counts), clipped at the full well;
4. gain, a **10-bit ADC**, the **0.45 gamma** table, **8-bit** output;
5. the **USB 1.1 compression**: at 640x480 the pwc camera has no uncompressed mode and
   squeezes every frame into a fixed byte budget (the driver's Kiara table); modelled as
   JPEG whose quality a rate controller keeps under that budget.

``vision/`` never imports this: it only receives the images. Noise comes from the ``rng``
the runner hands in (a child of the run's seeded tree), so the same seed gives the same
frames.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Callable, Sequence

import cv2
import numpy as np

# --- the sensor (1/4" VGA, 5.6 um pixels) --------------------------------------------------------
PIXEL_PITCH_M = 5.6e-6        # ICX098BQ (QuickCam 4000 Pro, same pwc type 740); OV7648 and MT9V011 also 5.6 um
# Full well at the output: the OV7648 sheet gives S/N 46 dB; at saturation the S/N is shot-limited,
# sqrt(N) = 10**(46/20) -> N = 10**4.6 = 39,800 e- (its photodiode "well capacity" is 60 ke-; the
# output clips first). MT9V011: SNR_max 45 dB -> 31,600 e-.
FULL_WELL_E = 40_000.0
# Read (temporal dark) noise: OV7648 dynamic range 62 dB = 20 log10(FW / sigma) -> 40,000 / 10**3.1
# = 31.7 e-; MT9V011: 60 dB with 31,600 e- -> 31.6 e-.
READ_NOISE_E = 32.0
ADC_BITS = 10                 # OV7620 "two 10 bit A/D converters"; MT9V011 "ADC resolution 10-bit"
GAMMA = 0.45                  # OV7648 key specification "Gamma correction 0.45" (also ITU-R BT.709's 0.45)
MAX_GAIN = 10 ** (24 / 20)    # OV7620: "the on chip AGC which can boost gain up to 24dB" (x15.8)
ROWS_PER_FRAME = 525          # OV7648 exposure "up to 523 x tROW" of a 525-row frame: 1 row .. 1 frame
# Electrons per second a pixel collects from a rendered value of 1.0 (a white reflector, rho = 1):
# the camera equation E_sensor = E_scene * T / (4 N**2) with E_scene = 500 lx (EN 12464-1: offices,
# writing and reading), lens f/2.0 and T = 0.9 (chosen: typical of the class), 4.09e15 photons
# s^-1 m^-2 per lux at 555 nm (683 lm/W), pixel area (5.6 um)**2, and 0.30 electrons per photon
# (chosen: QE x fill factor x colour filter of an interline CCD with microlenses) -> 1.08e6 e-/s.
WHITE_RATE_E_PER_S = 500.0 * 0.9 / (4 * 2.0 ** 2) * 4.09e15 * PIXEL_PITCH_M ** 2 * 0.30
# Auto-exposure target: the frame's mean output (gamma-encoded, 0..1). Chosen: mid-scale.
AE_TARGET = 0.5
# --- the USB 1.1 link ---------------------------------------------------------------------------------
# pwc-kiara.c, Kiara_table[VGA][fps][compression]: isochronous packet bytes per 1 ms USB frame at
# the driver's default "medium" compression (2): 5 fps 592, 10 fps 776, 15 fps 957; VGA has no
# uncompressed mode and no mode above 15 fps. Per frame: packet * 1000 / fps.
PWC_VGA_MEDIUM_PACKET_B = {5: 592, 10: 776, 15: 957}
RAW_YUV420_BYTES = 640 * 480 * 3 // 2    # 460,800 B: what pwc's buffers hold per VGA frame (philips.rst)
JPEG_QUALITY_START = 75
JPEG_QUALITY_STEP = 5


def pwc_mode_fps(camera_hz: float) -> int:
    """The pwc VGA frame rate a camera taking frames at ``camera_hz`` runs at (the next one up, at most 15)."""
    for fps in sorted(PWC_VGA_MEDIUM_PACKET_B):
        if camera_hz <= fps + 1e-9:
            return fps
    return max(PWC_VGA_MEDIUM_PACKET_B)


def pwc_frame_budget_bytes(camera_hz: float) -> int:
    """Compressed bytes per VGA frame at the driver's medium compression (77,600 B at 10 fps)."""
    fps = pwc_mode_fps(camera_hz)
    return round(PWC_VGA_MEDIUM_PACKET_B[fps] * 1000 / fps)


@dataclass(frozen=True)
class WebcamSpec:
    """The webcam's figures (defaults: the sourced constants above; a scenario's ``[camera]`` overrides)."""

    frame_rate_hz: float = 10.0                 # the sensor's frame rate: sets the longest exposure
    full_well_e: float = FULL_WELL_E
    read_noise_e: float = READ_NOISE_E
    white_rate_e_per_s: float = WHITE_RATE_E_PER_S
    ae_target: float = AE_TARGET
    max_gain: float = MAX_GAIN
    gamma: float = GAMMA
    adc_bits: int = ADC_BITS
    exposure_max_s: float | None = None         # None: one frame period
    exposure_min_s: float | None = None         # None: one row time
    motion_blur: bool = True
    compression_bytes: int | None = None        # None: the pwc budget at frame_rate_hz; 0: no compression

    @property
    def t_max(self) -> float:
        return self.exposure_max_s if self.exposure_max_s is not None else 1.0 / self.frame_rate_hz

    @property
    def t_min(self) -> float:
        return self.exposure_min_s if self.exposure_min_s is not None else 1.0 / (self.frame_rate_hz * ROWS_PER_FRAME)

    @property
    def budget_bytes(self) -> int:
        if self.compression_bytes is not None:
            return self.compression_bytes
        return pwc_frame_budget_bytes(self.frame_rate_hz)


@dataclass(frozen=True)
class BlurPath:
    """A moving marker in the image: its centre now ``(u, v)``, where it was when the exposure opened
    ``(u0, v0)``, the radius (px) of the patch that moves with it, and how far (rad, in the image's
    own (u, v) axes, ``atan2(dv, du)``) the patch turned about its centre since the exposure opened.

    The chassis moves rigidly: a pivot on one wheel (HOLD, ROLL2) or a spin is a turn about the
    marker centre as well as the centre's path, and at the plate's corners the turn is as large as
    the path (see ``Webcam.blur``)."""

    u: float
    v: float
    u0: float
    v0: float
    radius_px: float
    turn_rad: float = 0.0

    def at(self, f: float) -> np.ndarray:
        """The 2x3 affine map (image px -> image px) from where the patch's points are now to where
        they were at the fraction ``f`` of the exposure (0: it opens, 1: now): turned back by
        ``(1 - f) * turn_rad`` about the centre now, and shifted back by ``(1 - f) * (u - u0, v - v0)``."""
        a = -(1.0 - f) * self.turn_rad
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, -s, self.u - c * self.u + s * self.v - (1.0 - f) * (self.u - self.u0)],
                         [s, c, self.v - s * self.u - c * self.v - (1.0 - f) * (self.v - self.v0)]])


@dataclass(frozen=True)
class Exposure:
    """What the auto-exposure chose for one frame."""

    time_s: float
    gain: float
    jpeg_quality: int | None = None
    jpeg_bytes: int | None = None


class NoiseAhead:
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


class Webcam:
    """The webcam's image chain (see the module docstring); one instance per camera, it keeps the
    rate controller's JPEG quality from frame to frame as the camera's encoder does."""

    def __init__(self, spec: WebcamSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        self.noise = NoiseAhead(rng)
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

