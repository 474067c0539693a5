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
the runner hands in (a child of the run's seeded tree, which seeds the camera's own OpenCV
generator: :class:`NoiseAhead`), so the same seed gives the same frames. Each step is a named
method (``auto_exposure``, ``blur``, ``expose``, ``digitise``, ``_compress``), and each of its
full-frame passes one OpenCV call or one numpy ufunc in place.
"""

from __future__ import annotations

import math
from concurrent.futures import Future, ThreadPoolExecutor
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
    """The webcam's standard-normal draws, one frame ahead on the camera's own thread.

    OpenCV's ``cv2.randn`` fills a float32 array about 8x faster than numpy's float32 normals
    (a multiply-with-carry generator and Marsaglia's ziggurat), but draws from the calling
    thread's default generator (``cv::theRNG()``, thread-local; the Python binding has no RNG
    object). So each camera keeps one worker thread, seeded once with a 31-bit seed drawn from
    ``rng``, and only that thread draws from its generator: the camera's stream is its own,
    whatever other cameras and threads do, and the same seed gives the same stream.

    :meth:`take` returns the next ``n`` values of that stream, exactly as ``cv2.setRNGSeed(seed)``
    and then ``cv2.randn`` in line would (the stream does not depend on how its draws are split
    into calls), then has the worker draw as many again while the physics and firmware between
    frames run (``randn`` releases the GIL).
    """

    def __init__(self, rng: np.random.Generator) -> None:
        self.seed = int(rng.integers(0, 2 ** 31))     # setRNGSeed takes a C int
        self._carry = np.empty(0, np.float32)          # drawn, not yet handed out
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="webcam-noise")
        self._worker.submit(cv2.setRNGSeed, self.seed)
        self._ahead: Future | None = None

    @staticmethod
    def _draw(n: int) -> np.ndarray:
        out = np.empty(n, np.float32)
        cv2.randn(out, 0.0, 1.0)
        return out

    def take(self, shape: tuple[int, ...]) -> np.ndarray:
        n = math.prod(shape)
        have = self._carry
        if self._ahead is not None:
            more = self._ahead.result()
            have = more if not len(have) else np.concatenate([have, more])
        if len(have) < n:
            more = self._worker.submit(self._draw, n - len(have)).result()
            have = more if not len(have) else np.concatenate([have, more])
        out, self._carry = have[:n], have[n:]
        self._ahead = self._worker.submit(self._draw, n)
        return out.reshape(shape)


def _plane(a: np.ndarray) -> np.ndarray:
    """``a`` as one 2-D single-channel plane (a view where ``a`` is contiguous): OpenCV reads an
    HxWx3 array as three channels and a Python scalar as a Scalar for the first channel only."""
    return a.reshape(a.shape[0], -1) if a.ndim > 1 else a.reshape(-1, 1)


class Webcam:
    """The webcam's image chain (see the module docstring); one instance per camera, it keeps the
    rate controller's JPEG quality from frame to frame as the camera's encoder does.

    Every full-frame step is one OpenCV call over the frame's values (or one numpy ufunc in
    place), on one float32 plane the chain owns."""

    def __init__(self, spec: WebcamSpec, rng: np.random.Generator) -> None:
        if not 1 <= spec.adc_bits <= 16:
            raise ValueError(f"adc_bits {spec.adc_bits}: the chain's codes are 16-bit, expected 1..16")
        self.spec = spec
        self.rng = rng
        self.noise = NoiseAhead(rng)
        self.quality = JPEG_QUALITY_START
        self.last: Exposure | None = None
        levels = 2 ** spec.adc_bits
        codes = np.arange(levels) / (levels - 1)
        self._gamma_lut = np.round(255.0 * codes ** spec.gamma).astype(np.uint8)
        # The gamma table over every 16-bit value: a code past the ADC's top reads the top entry,
        # so the table is also the ADC's ceiling (cv2.LUT takes 16-bit input since opencv/opencv#27918, in OpenCV 5.1)
        self._code_lut = self._gamma_lut[np.minimum(np.arange(2 ** 16), levels - 1)]

    # --- 1. auto-exposure ---------------------------------------------------------------------------
    def auto_exposure(self, radiance: np.ndarray) -> tuple[float, float]:
        """(exposure s, gain) that put the frame's mean gamma-encoded output at ``ae_target``.

        Solved on a 1/8-scale copy without noise. The mean output of exposure x gain ``eg`` is
        ``mean(min(lum * k * eg, 1) ** gamma)`` (``k`` = white rate / full well): with the ``j``
        brightest pixels saturated it is ``(j + (k eg)**gamma * S_j) / n``, ``S_j`` the sum of
        ``lum**gamma`` over the others. So sorted luminances and their suffix sums give it at every
        saturation point, a binary search finds the segment that holds the target, and that
        segment's closed form gives ``eg`` (the root the bisection of earlier versions converged
        to). The exposure takes it first; only past the longest exposure does the gain rise.
        """
        s = self.spec
        small = cv2.resize(radiance, (radiance.shape[1] // 8, radiance.shape[0] // 8), interpolation=cv2.INTER_AREA)
        lum = small @ np.array([0.299, 0.587, 0.114], np.float32) if small.ndim == 3 else small
        lum = np.sort(lum.ravel().astype(np.float64))[::-1]
        target = s.ae_target * lum.size                     # n x the target mean
        lum = lum[lum > 0.0]                                 # black pixels add 0 at any exposure
        lo, hi = s.t_min * 1.0, s.t_max * s.max_gain
        eg = hi                                              # black, or too dark to reach the target
        if lum.size:
            g = s.gamma
            rest = np.append(np.cumsum((lum ** g)[::-1])[::-1], 0.0)   # rest[j] = S_j
            at_break = np.arange(lum.size) + lum ** -g * rest[:-1]     # n x mean at k eg = 1 / lum[j]
            j = int(np.searchsorted(at_break, target))       # saturated pixels at the root
            if rest[j] > 0.0:
                eg = ((target - j) / rest[j]) ** (1.0 / g) * s.full_well_e / s.white_rate_e_per_s
        eg = min(max(eg, lo), hi)
        t = min(max(eg, s.t_min), s.t_max)
        return float(t), float(max(1.0, eg / t))

    # --- 2. motion blur --------------------------------------------------------------------------------
    @staticmethod
    def blur(radiance: np.ndarray, paths: Sequence[BlurPath], *, in_place: bool = False) -> np.ndarray:
        """Average each path's patch over its rigid positions during the exposure (a box in time).

        At the fraction ``f`` of the exposure (0: it opens, 1: now) the patch stands turned back by
        ``(1 - f) * turn_rad`` about its centre, and its centre back by ``(1 - f) * (u - u0, v - v0)``.
        The whole patch moves, floor included: the floor under a marker is uniform, so this
        only smears a shadow edge that happens to lie within the patch by the same few pixels.
        Every patch is read from ``radiance`` as it came (overlapping patches do not see each
        other's blur); ``in_place``: the blurred patches are written into ``radiance`` itself.
        """
        h, w = radiance.shape[:2]
        blurred = []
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
            patch = radiance[by0:by1, bx0:bx1]
            n = max(2, int(math.ceil(length + arc)) + 1)   # sub-positions no more than 1 px apart
            acc = np.zeros_like(patch)
            for k in range(n):
                m = p.at(k / (n - 1))                    # 0: exposure opens (u0, v0) .. 1: now (u, v)
                m[:, 2] += m[:, :2] @ (bx0, by0) - (bx0, by0)      # in the patch's own pixels
                acc += cv2.warpAffine(patch, m.astype(np.float32), (bx1 - bx0, by1 - by0),
                                      flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            acc /= n
            blurred.append((slice(y0, y1), slice(x0, x1), acc[y0 - by0:y1 - by0, x0 - bx0:x1 - bx0]))
        if not blurred:
            return radiance
        out = radiance if in_place else radiance.copy()
        for rows, cols, acc in blurred:
            out[rows, cols] = acc
        return out

    # --- 3. shot and read noise ---------------------------------------------------------------------
    def expose(self, radiance: np.ndarray, t: float) -> np.ndarray:
        """Electrons of an exposure ``t`` s, with shot and read noise: ``radiance`` x white rate x
        ``t`` plus ``sqrt(signal + read**2)`` x a standard normal. Overwrites ``radiance``
        (float32, C-contiguous) and returns it; the full well's clip is the ADC's (see digitise)."""
        s = self.spec
        electrons = _plane(radiance)
        cv2.multiply(electrons, s.white_rate_e_per_s * t, dst=electrons)
        sigma = cv2.add(electrons, s.read_noise_e ** 2)
        cv2.sqrt(sigma, dst=sigma)
        cv2.accumulateProduct(self.noise.take(electrons.shape), sigma, electrons)   # += noise x sigma
        return radiance

    # --- 4. gain, ADC, gamma ------------------------------------------------------------------------
    def digitise(self, electrons: np.ndarray, gain: float, *, in_place: bool = False) -> np.ndarray:
        """Electrons -> 8-bit output: clip at the full well, gain, the 10-bit ADC, the gamma table.
        ``in_place``: ``electrons`` (float32) may be overwritten.

        One conversion to 16-bit codes (the gain and the ADC's scale in one multiply, rounded half
        to even as ``np.rint`` and saturated at 0, as the ADC's floor), then one table read: the
        table's entries past the ADC's top code are its top output. At a gain >= 1 the full
        well clips nothing the ADC's ceiling does not: ``min(e, fw) * gain * top / fw`` and
        ``e * gain * top / fw`` both reach the top code once ``e >= fw``."""
        s = self.spec
        levels = 2 ** s.adc_bits - 1
        e = np.asarray(electrons)
        if gain < 1.0:
            e = np.minimum(e, e.dtype.type(s.full_well_e), out=e if in_place else None)
        codes = cv2.multiply(_plane(e), gain * levels / s.full_well_e, dtype=cv2.CV_16U)
        return cv2.LUT(codes, self._code_lut).reshape(e.shape)

    # --- 5. the USB link's compression -------------------------------------------------------------------
    def _compress(self, rgb: np.ndarray) -> tuple[np.ndarray, int, int]:
        """JPEG at the highest quality (in steps of 5) that the frame budget allows, as a rate
        controller would: step down until it fits, step up next frame if it fits with room.
        (At the pwc budget the lab's frames fit at the top quality: one encode a frame.)"""
        budget = self.spec.budget_bytes
        bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)           # the encoder reads BGR
        q = self.quality
        while True:
            ok, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, q])
            if len(jpg) <= budget or q <= JPEG_QUALITY_STEP:
                break
            q -= JPEG_QUALITY_STEP
        self.quality = min(95, q + JPEG_QUALITY_STEP) if len(jpg) < 0.8 * budget else q
        return cv2.imdecode(jpg, cv2.IMREAD_COLOR_RGB), q, int(len(jpg))

    # --- the chain --------------------------------------------------------------------------------------
    def capture(self, frame: np.ndarray,
                paths_for: Callable[[float], Sequence[BlurPath]] | None = None) -> np.ndarray:
        """The webcam's 8-bit RGB frame of the rendered ``frame`` (HxWx3 uint8, linear radiance).

        ``paths_for(exposure_s)`` gives the moving markers' :class:`BlurPath` for an exposure
        of that length (the runner knows the robots' velocities); None: nothing moves.
        """
        s = self.spec
        radiance = np.multiply(frame, np.float32(1.0 / 255.0), dtype=np.float32)
        t, gain = self.auto_exposure(radiance)                       # 1
        if s.motion_blur and paths_for is not None:
            radiance = self.blur(radiance, paths_for(t), in_place=True)   # 2
        electrons = self.expose(radiance, t)                         # 3
        out = self.digitise(electrons, gain, in_place=True)          # 4
        quality = size = None
        if s.budget_bytes:
            out, quality, size = self._compress(out)                 # 5
        self.last = Exposure(t, gain, quality, size)
        return out
