"""The lab's clocks: when the webcam takes a frame, when the visual server has recognised it,
in which order its fixes go out, and how fast each TMote's CPU runs.

None of the lab's clocks were locked together. The thesis says so of the localisations
(§5.1, "Retroazione visiva"): the server sends one "in maniera asincrona ad ogni
riconoscimento del marker, quindi la sequenza di campioni generata ... è casuale". A twin
whose camera, recogniser and motes all tick exactly can lock their phases in a way the lab
never did (one TMote then misses the same other robot every cycle). Two models, by the
scenario's ``[timing] model``:

* ``"lab"`` (the default): each clock drawn from the run's generator tree, with the spreads
  below, every one scaled by ``jitter_scale`` (0 keeps the means and removes the spread);
* ``"lockstep"``: the exact timing the twin had before, kept for tests and comparison (a frame
  every ``1 / camera_hz`` from 0.5 s, a fixed 100 ms recognition shared equally by the
  markers in robot-id order, every mote's CPU at its nominal clock). This module is not used.

What ``"lab"`` draws, and from what (docs/design/timing.md has the
derivations and the measurements):

* **The webcam's frame clock.** The camera runs free at its mode's rate, from its own crystal:
  its period is off the PC's by up to :data:`CAMERA_CLOCK_PPM` (once per run), and its phase at
  t = 0 is uniform over one period. A frame reaches the PC :data:`TRANSFER_FRACTION` of a
  period after the moment it shows (the compressed VGA frame streams over USB 1.1 at the mode's
  isochronous rate, one frame per frame period, and the picture's middle row is read out half
  way through), plus up to one USB frame (:data:`USB_FRAME_S`) for its last packet.
* **The recogniser.** Each frame's recognition takes a Gamma-distributed time with the §5.4
  mean (the caller gives it: the visual server's ``RECOGNITION_LATENCY_S``, ~100 ms) and the
  coefficient of variation :data:`RECOGNITION_CV` measured on the twin's own full-frame SIFT on
  its own rendered frames (``benchmarks/bench_recognition_time.py``). The recogniser takes the
  newest frame that has reached the PC when it becomes free, or waits for the next one; frames
  nobody takes are skipped.
* **The fixes' order.** ViPR matches a frame's features against every model of its database at
  once and votes (§5.4), so a frame's fixes are known together at the end of its recognition
  (the benchmark: the frame's own features take 82-93 % of the time, each marker's matching
  about 1.5 ms after them); they are written, one critical section each (§5.3), in the order
  of their votes, and the sender sends each as it comes (the gateway's SLIP line then spaces
  them 3.65 ms apart, hardware/radio.py). In vision mode the twin ranks them by their RANSAC
  inliers. Truth mode has no votes: it draws each robot's inliers from the Gaussian the twin's
  own recogniser gives that marker (:data:`INLIERS_BY_MARKER`, measured by the benchmark) and
  ranks by them, so a marker that matches weakly (robot 2's, 14.5 inliers against 20-23 for
  most) comes last most of the time there too, and the others change places from frame to frame.
* **Each TMote's CPU clock.** MCLK is the MSP430's DCO, set once at boot by Contiki's
  ``msp430_init_dco`` to 600 cycles per ACLK/8 period (2.4576 MHz; it stops within one count of
  600, +-0.17 %) and drifting after that with temperature (the MSP430F1611 datasheet, SLAS368:
  about -0.38 %/degC). Each mote's MCLK is off nominal by a uniform draw within
  +-:data:`MCLK_SPREAD`, once per run: its busy waits and its UART run that much slower or
  faster. The crystal clocks (the motes' 32 kHz, the camera's, the PC's) drift by parts per
  million and are otherwise exact here.

This module imports nothing of the project (the sim/ layer is the bottom of the package).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

TIMING_MODELS = ("lab", "lockstep")
MAX_JITTER_SCALE = 4.0          # a scenario's jitter_scale: 0 .. 4 (the benchmarks sweep 0.5, 1, 2)

CAMERA_CLOCK_PPM = 100.0        # a consumer webcam's frame clock against the PC's: its crystal's tolerance
TRANSFER_FRACTION = 0.5         # a frame reaches the PC half a frame period after its middle row's exposure
USB_FRAME_S = 1e-3              # USB 1.1 full speed: the frame's last isochronous packet lands in a 1 ms frame
# Measured with benchmarks/bench_recognition_time.py (roundabout, vision, 4 and 8 robots,
# 2026-12-24): whole-frame SIFT times vary with a CV of 0.08-0.13 from frame to frame.
RECOGNITION_CV = 0.10
MCLK_SPREAD = 0.01              # each TMote's MCLK within +-1 %: the DCO's calibration and its drift since boot
# Each marker's RANSAC inliers in the visual server's fixes (mean, standard deviation), measured
# with benchmarks/bench_recognition_time.py --robots 8 (roundabout, vision, seed 1, 20 s,
# 2026-12-24): truth mode ranks a frame's fixes by draws from these.
INLIERS_BY_MARKER: dict[int, tuple[float, float]] = {
    1: (22.8, 2.9), 2: (14.5, 2.4), 3: (23.4, 2.7), 4: (23.5, 4.0),
    5: (16.5, 2.9), 6: (22.2, 5.6), 7: (21.9, 5.1), 8: (20.5, 3.6)}


@dataclass(frozen=True)
class Recognition:
    """One frame the recogniser takes: when it shows the scene, when its recognition starts,
    and when its fixes are known (all exact simulated seconds)."""

    frame_t: float
    start_s: float
    ready_s: float


def gamma_time(rng: np.random.Generator, mean_s: float, cv: float) -> float:
    """A positive time with mean ``mean_s`` and coefficient of variation ``cv`` (0: exactly the mean)."""
    if cv <= 0.0:
        return float(mean_s)
    shape = 1.0 / (cv * cv)
    return float(rng.gamma(shape, mean_s / shape))


class LabFrames:
    """The webcam's free-running frames and the recogniser's newest-frame loop.

    ``period_s`` is the camera's nominal frame period, ``first_s`` when streaming starts (the
    first frame taken shows the scene at or after it), ``recognition_mean_s`` the mean time the
    recogniser takes per frame. Call :meth:`capture` at each :attr:`next_capture_s`, in order:
    the frames the recogniser takes, and when their fixes are known (the skipped ones are
    counted in :attr:`skipped`).
    """

    def __init__(self, rng: np.random.Generator, period_s: float, *, first_s: float,
                 recognition_mean_s: float, scale: float = 1.0) -> None:
        if not (period_s > 0 and recognition_mean_s >= 0 and 0 <= scale <= MAX_JITTER_SCALE):
            raise ValueError(f"LabFrames: period {period_s} s, recognition {recognition_mean_s} s, "
                             f"jitter scale {scale}")
        self.rng = rng
        self.nominal_period_s = float(period_s)
        self.scale = float(scale)
        self.recognition_mean_s = float(recognition_mean_s)
        self.period_s = period_s * (1.0 + scale * CAMERA_CLOCK_PPM * 1e-6 * float(rng.uniform(-1.0, 1.0)))
        self.phase_s = float(rng.uniform(0.0, self.period_s)) if scale > 0 else 0.0
        self.transfer_s = TRANSFER_FRACTION * period_s
        self._k = max(0, math.ceil((first_s - self.phase_s) / self.period_s - 1e-12))
        self._next = self._frame(self._k)
        self.busy_until = -math.inf
        self.taken = 0
        self.skipped = 0
        self._pending = self._next_taken()   # the next frame the recogniser takes: (shown, start)

    def _frame(self, k: int) -> tuple[float, float]:
        shown = self.phase_s + k * self.period_s
        return shown, shown + self.transfer_s + self.scale * USB_FRAME_S * float(self.rng.random())

    def _advance(self) -> tuple[float, float] | None:
        """Decide the next frame: (when it shows the scene, when its recognition starts), or None
        when the recogniser skips it (busy, and a newer frame will have arrived when it is free)."""
        shown, arrives = self._next
        self._k += 1
        self._next = self._frame(self._k)
        free = self.busy_until
        if arrives >= free:
            return shown, arrives               # the recogniser waits for this frame
        if self._next[1] > free:
            return shown, free                  # busy until after it came: the newest one when free
        self.skipped += 1
        return None

    def _next_taken(self) -> tuple[float, float]:
        """Skip ahead to the next frame the recogniser takes. A skipped frame changes nothing but
        the camera's jitter draws, which come in the same order as frame by frame, so the
        scheduler needs an event only at the frames that are taken."""
        while (taken := self._advance()) is None:
            pass
        return taken

    @property
    def next_capture_s(self) -> float:
        """When the next frame the recogniser takes shows the scene (exact)."""
        return self._pending[0]

    def capture(self) -> Recognition:
        """The next frame the recogniser takes (at :attr:`next_capture_s`) and when its fixes are known."""
        shown, start = self._pending
        ready = start + gamma_time(self.rng, self.recognition_mean_s, self.scale * RECOGNITION_CV)
        self.busy_until = ready
        self.taken += 1
        self._pending = self._next_taken()     # decided now that the recogniser's next free time is known
        return Recognition(shown, start, ready)


def mclk_factor(rng: np.random.Generator, scale: float = 1.0) -> float:
    """One TMote's MCLK over its nominal 2.4576 MHz: uniform within +-MCLK_SPREAD x scale."""
    return 1.0 + scale * MCLK_SPREAD * float(rng.uniform(-1.0, 1.0))


class LabTiming:
    """The lab model's draws for one run: the frames, the truth-mode fix order, each mote's MCLK.

    ``seq`` is the run's timing child of its seed tree; each part gets its own child, so the
    number of frames a run takes never shifts a mote's draw.
    """

    def __init__(self, seq: np.random.SeedSequence, robot_ids: Sequence[int], *, frame_period_s: float,
                 first_s: float, recognition_mean_s: float, scale: float = 1.0) -> None:
        frames_seq, order_seq, motes_seq = seq.spawn(3)
        self.scale = float(scale)
        self.frames = LabFrames(np.random.default_rng(frames_seq), frame_period_s, first_s=first_s,
                                recognition_mean_s=recognition_mean_s, scale=scale)
        self._order = np.random.default_rng(order_seq)
        ids = sorted(int(i) for i in robot_ids)
        self.mclk = {rid: mclk_factor(np.random.default_rng(s), scale)
                     for rid, s in zip(ids, motes_seq.spawn(len(ids)))}

    def fix_order(self, robot_ids: Sequence[int]) -> list[int]:
        """The order a frame's fixes are written in when no recogniser ranks them (truth mode):
        by votes drawn from each marker's inliers (:data:`INLIERS_BY_MARKER`, the spread times the
        jitter scale; most first, ties by id). One draw per robot per frame, always."""
        ids = list(robot_ids)
        noise = self._order.standard_normal(len(ids))
        votes = [INLIERS_BY_MARKER[rid][0] + self.scale * INLIERS_BY_MARKER[rid][1] * float(z)
                 for rid, z in zip(ids, noise)]
        return [rid for _, rid in sorted(zip(votes, ids), key=lambda vr: (-vr[0], vr[1]))]
