"""The five Sharp GP2D12 IR rangefinders and the PSoC_APF's analog front end.

The part is the Sharp GP2D12 (10-80 cm, analog output): the thesis's fit
``a e^(hV) + c e^(dV)`` is a GP2D12-class curve over the 10-50 cm it evaluates, and
rules out the GP2D120 (4-30 cm) and GP2Y0A02 (20-150 cm); docs/design/plant.md
("The Sharp IR chain") gives the comparison and every source. Nothing here comes from
the firmware's fit: the physics is the sensor's own, the firmware keeps its calibration.

One sensor, as the datasheet describes it:

* **Characteristic** (:func:`gp2d12_voltage`): a triangulating PSD gives an output
  that falls as ``1/(d + d0)`` from 10 to 80 cm; below the peak distance the returned
  spot runs off the detector and the output *folds back* toward the no-return level;
  with nothing within 80 cm it sits at that no-return level.
* **Beam** (:meth:`IrArray.measure`): ``BEAM_RAYS`` MuJoCo rays (``mj_ray``) across
  the beam in the horizontal plane -- a ``BEAM_APERTURE_M`` wide spot diverging over
  ``BEAM_FULL_ANGLE_DEG`` -- combined as the PSD would: the centroid of the returned
  light, so each ray's output weighted by its share of the spot and ``1/d^2``. The
  nearest surface in the beam dominates.
* **Measurement cycle**: powered at ``select`` (the PSoC powers one sensor at a time),
  the sensor measures for ``T`` = 38.3 +- 9.6 ms per measurement (one ``T`` per unit,
  drawn once), and holds each result on its output from ``OUTPUT_DELAY_S`` after the
  measurement ends until the next one; before the first result the output is unstable
  (the twin gives the no-return level). A PSoC read 67 ms after power-on therefore sees
  the first or second completed measurement, never a live range. A measurement whose
  output would come only after the next read (and its select) is counted and its noise
  drawn, but not cast: no event, no rays (:meth:`IrArray._schedule`).
* **Noise**: each measurement's held output carries seeded Gaussian noise of
  ``IR_NOISE_V`` rms, the same at every distance.

Then the PSoC's 11-bit signed delta-sigma ADC: ``acquisi = round((V - Vref)/Vref * 1024)``.

:class:`IrArray` is the register face PSoC_APF sees (analog mux ``select`` + ADC
``read``) and is the only code that casts the IR rays.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from rain_twin.core import names
from rain_twin.sim.scheduler import Scheduler, Task

# --- the PSoC_APF's ADC (the hardware's own copy; tests/unit/test_hardware.py checks it agrees
# with the firmware's #defines in psoc/psoc_apf.py) -------------------------------------
ADC_VREF_V = 2.5                 # DELSIG11 reference: input 0..2 Vref = 0..5 V
ADC_MIN_CODE = -1024             # 11-bit signed result
ADC_MAX_CODE = 1023

# --- GP2D12 characteristic (Sharp GP2D12/GP2D15 datasheet, Ta = 25 C, Vcc = 5 V, white
# Kodak R-27 card) ----------------------------------------------------------------------------
# Datasheet: range 10..80 cm; Vo(80 cm) = 0.25/0.40/0.55 V (min/typ/max); dVo(80 -> 10 cm)
# = 1.75/2.00/2.25 V, so Vo(10 cm) = 2.40 V typ. The shape between is the triangulation law
# V = A/(d + d0) + V0; A, d0, V0 are Acroname's GP2D12 linearisation (range_cm =
# 6787/(ADC10 - 3) - 4 on a 10-bit, 5 V ADC), which gives 0.410 V at 80 cm and 2.384 V at
# 10 cm: both within 0.02 V of the datasheet's typical values.
GP2D12_A_VCM = 6787.0 * 5.0 / 1023.0     # 33.17 V cm
GP2D12_D0_CM = 4.0
GP2D12_V0_V = 3.0 * 5.0 / 1023.0          # 0.0147 V
GP2D12_MAX_RANGE_CM = 80.0                # datasheet range; farther surfaces return no usable spot
# No return (nothing within 80 cm, or the spot off the detector): the datasheet gives no
# figure; the twin outputs the 80 cm level, the farthest a surface can be and be measured.
V_NO_RETURN = GP2D12_A_VCM / (GP2D12_MAX_RANGE_CM + GP2D12_D0_CM) + GP2D12_V0_V   # 0.410 V
# Fold-back: the datasheet's curve peaks just inside its 10 cm range limit and falls again
# closer in. Max output ~2.45 V (J.-C. Zufferey's GP2D12 application note: "maximum output
# voltage of about 2.45 V"; Sharp's Japanese GP2D12 page: output <= 2.5 V, falling again
# below 10 cm). The 1/(d + d0) law reaches 2.47 V at 9.5 cm: the peak. Below it the
# returned spot leaves the PSD (lens centres 20 mm apart, datasheet outline) and the
# output falls to the no-return level at contact, where no light reaches the receiver.
# The shape of that fall (a quarter sine, flat at the peak) is chosen; the datasheet only
# draws it.
D_PEAK_CM = 9.5
V_PEAK = GP2D12_A_VCM / (D_PEAK_CM + GP2D12_D0_CM) + GP2D12_V0_V                    # 2.472 V

# --- output noise -------------------------------------------------------------------------------
# Zufferey's application note: "Noise on the analog output: < 200 mV", and its standard
# deviation "does not depend on the measured distance". Read as a +-3 sigma envelope: 33 mV
# rms on each measurement's held output (chosen; the scenario key faults.ir_noise_v overrides).
IR_NOISE_V = 0.200 / 6.0
DEAD_SENSOR_V = 0.0                       # a dead sensor drives no output
_READ_EPS_S = 1e-12                       # an output due at the read's own time is read

# --- measurement cycle (datasheet Fig. 3 timing chart) ----------------------------------------
MEASUREMENT_PERIOD_S = 0.0383             # 38.3 ms ...
MEASUREMENT_PERIOD_TOL_S = 0.0096         # ... +- 9.6 ms: one period per unit, uniform in the band
OUTPUT_DELAY_S = 0.005                    # "5.0 ms MAX" from the end of a measurement to its output

# --- beam ----------------------------------------------------------------------------------------
# The datasheet gives no beam angle ("very directional, due to the IR LED": Zufferey). The
# emitter spot is ~6 mm across at ~25 cm (abrobotics' GP2D12 page: "approximately 1/4 inch
# diameter at a range of around 10 inches"); Sharp's own 5-beam GP2Y3A002K of the same family
# resolves 5 deg per beam, an upper bound on one beam's width. Chosen: a 6 mm spot at the
# lens diverging over 3 deg full angle (2 cm wide at 25 cm, 4.8 cm at 80 cm), sampled by 5
# rays across it in the horizontal plane (edge rays carry half weight: a uniform spot
# integrated by the trapezoid rule).
BEAM_APERTURE_M = 0.006
BEAM_FULL_ANGLE_DEG = 3.0
BEAM_RAYS = 5
_BEAM_U = np.linspace(-1.0, 1.0, BEAM_RAYS)                 # position across the beam, -1..1
_BEAM_WEIGHT = np.where(np.abs(_BEAM_U) == 1.0, 0.5, 1.0)
# per ray: its origin's offset across the aperture (m), and cos / sin of its angle off the axis
_BEAM_RAY_GEOMETRY = tuple((float(u) * (BEAM_APERTURE_M / 2),
                            math.cos(u * (math.radians(BEAM_FULL_ANGLE_DEG) / 2)),
                            math.sin(u * (math.radians(BEAM_FULL_ANGLE_DEG) / 2))) for u in _BEAM_U)
# What the beam sees: walls, obstacles (group 0) and robots (visual 2, collision 3); not the
# shadow occluders hung over the floor (group 1, world/lighting.py).
IR_GEOMGROUP = np.array([1, 0, 1, 1, 0, 0], dtype=np.uint8)


def gp2d12_voltage(range_cm: float) -> float:
    """Noise-free GP2D12 output for one surface ``range_cm`` away along the beam.

    ``range_cm < 0`` (no hit) or beyond 80 cm is no return. At and beyond the peak
    distance: the ``1/(d + d0)`` law; closer in: the fold-back, from the peak down to
    the no-return level at contact.
    """
    if range_cm < 0 or range_cm > GP2D12_MAX_RANGE_CM:
        return V_NO_RETURN
    if range_cm >= D_PEAK_CM:
        return GP2D12_A_VCM / (range_cm + GP2D12_D0_CM) + GP2D12_V0_V
    return V_NO_RETURN + (V_PEAK - V_NO_RETURN) * math.sin(0.5 * math.pi * range_cm / D_PEAK_CM)


def psd_combine(ranges_cm, weights=None) -> float:
    """The output for one beam sampled by rays at ``ranges_cm`` (-1: no hit).

    The PSD reports the centroid of the light that comes back: each ray's output weighted
    by its share of the spot (``weights``, default uniform) and the returned power
    ``1/d^2`` (taken at the peak distance when closer: inside the fold-back the loss of
    light is already in the ray's output). Rays without a return carry no light; with no
    light at all the output is the no-return level.
    """
    r = np.asarray(ranges_cm, dtype=float)
    w = np.ones_like(r) if weights is None else np.asarray(weights, dtype=float)
    hit = (r >= 0) & (r <= GP2D12_MAX_RANGE_CM)
    if not hit.any():
        return V_NO_RETURN
    rh = r[hit]
    power = w[hit] / np.maximum(rh, D_PEAK_CM) ** 2
    volts = np.array([gp2d12_voltage(x) for x in rh])
    return float(np.dot(power, volts) / power.sum())


def adc_counts(volts: float) -> int:
    """The 11-bit signed ADC (Vref = 2.5 V, input 0..5 V)."""
    code = round((volts - ADC_VREF_V) / ADC_VREF_V * 1024.0)
    return int(np.clip(code, ADC_MIN_CODE, ADC_MAX_CODE))


class IrArray:
    """One robot's five GP2D12s S1..S5 behind the APF's analog mux and ADC.

    ``scheduler`` runs the powered sensor's measurements at their own times; ``rng`` (the
    robot's IR generator) draws each unit's measurement period once and every measurement's
    noise. ``dead`` lists sensor indices (0..4) that output nothing (0 V, no noise: the
    firmware reads thousands of cm, "nothing in range") -- a fault a scenario can inject.
    ``select(i)`` powers sensor ``i`` alone (``PRT2DR = 0; ... |= vcc``) and routes it to
    the ADC; ``read()`` converts what that sensor holds on its output now.
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, robot_id: int,
                 rng: np.random.Generator, scheduler: Scheduler, *,
                 noise_v: float = IR_NOISE_V, dead: frozenset[int] = frozenset()) -> None:
        self.model = model
        self.data = data
        self.robot_id = robot_id
        self.rng = rng
        self.scheduler = scheduler
        self.noise_v = float(noise_v)
        self.dead = frozenset(dead)
        self._sites = [model.site(names.robot(robot_id, n)).id for n in names.IR_SENSORS]
        self._body = int(model.body(names.robot(robot_id, names.CHASSIS_BODY)).id)
        self._geomid = np.zeros(1, dtype=np.int32)
        # one measurement period per unit, fixed for the run (datasheet 38.3 +- 9.6 ms)
        self.period_s = tuple(float(p) for p in rng.uniform(
            MEASUREMENT_PERIOD_S - MEASUREMENT_PERIOD_TOL_S,
            MEASUREMENT_PERIOD_S + MEASUREMENT_PERIOD_TOL_S, len(names.IR_SENSORS)))
        self.selected: int | None = None
        self.powered_at = 0.0
        self.measurements = 0                      # completed measurements of the powered sensor
        self._held: list[tuple[float, float]] = []  # (time the output takes it, volts)
        self._task: Task | None = None
        self._names = tuple(f"rain{robot_id}/ir_s{i + 1}" for i in range(len(names.IR_SENSORS)))
        # the task that reads the ADC and then selects the next sensor (the APF's PWM interrupt);
        # when set, measurements whose output comes after its next run are not cast (_schedule)
        self.reader: Task | None = None
        self.unread = 0                            # of the measurements, those nobody could read

    # --- the optics -----------------------------------------------------------------------------
    def ray_ranges_m(self, index: int) -> np.ndarray:
        """The ``BEAM_RAYS`` ranges (m) across sensor ``index``'s beam now, -1 for no hit."""
        sid = self._sites[index]
        px, py, pz = self.data.site_xpos[sid].tolist()
        m = self.data.site_xmat[sid].tolist()           # row-major 3x3; the beam axis is its z column
        ax, ay, az = m[2], m[5], m[8]
        n = math.sqrt(ay * ay + ax * ax)
        lx, ly = -ay / n, ax / n                         # z x axis, normalised: the beam's lateral
        out = np.empty(BEAM_RAYS)
        model, data, body, gid = self.model, self.data, self._body, self._geomid
        for k, (off, c, s_) in enumerate(_BEAM_RAY_GEOMETRY):   # plain floats: 3-vectors in numpy cost more
            out[k] = mujoco.mj_ray(model, data, np.array((px + off * lx, py + off * ly, pz)),
                                   np.array((c * ax + s_ * lx, c * ay + s_ * ly, c * az)), IR_GEOMGROUP, 1,
                                   body, gid)
        return out

    def range_m(self, index: int) -> float:
        """The centre ray's range (m) for sensor ``index`` (0 = S1), -1 for no hit (a probe)."""
        return float(self.ray_ranges_m(index)[BEAM_RAYS // 2])

    def true_voltage(self, index: int) -> float:
        """The noise-free output sensor ``index`` would measure now (a probe; no timing)."""
        r = self.ray_ranges_m(index)
        return psd_combine(np.where(r >= 0, r * 100.0, -1.0), _BEAM_WEIGHT)

    # --- the measurement cycle ----------------------------------------------------------------
    def _measure(self, channel: int, end_s: float) -> None:
        """One measurement of the powered sensor, sampled at the middle of its window."""
        if channel != self.selected:
            return
        v = self.true_voltage(channel)
        if self.noise_v > 0:
            v += self.noise_v * float(self.rng.standard_normal())
        self._held = [*self._held[-1:], (end_s + OUTPUT_DELAY_S, v)]
        self.measurements += 1
        self._schedule(channel, end_s)

    def _schedule(self, channel: int, start_s: float) -> None:
        """Queue the measurement that runs from ``start_s`` for one period.

        A measurement whose output comes only after the reader's next read (:attr:`reader`, the
        APF's PWM interrupt, which reads and then powers the next sensor) is one nobody reads: its
        noise is drawn now, in its turn, and it is counted, but it gets no event and casts no rays;
        the one after it is queued instead. The sensor still measures in the real part, and the
        firmware could not tell: the read before the output sees the measurement before, as
        :meth:`output_voltage` would, and the select at that read starts a new cycle.
        """
        sched = self.scheduler
        period = self.period_s[channel]
        mid = start_s + period / 2
        mid_step = sched.step_after(max(0.0, mid - sched.now))
        read_step = sched.next_run_step(self.reader) if self.reader is not None else None
        while (read_step is not None and mid_step < read_step
               and start_s + period + OUTPUT_DELAY_S > read_step * sched.timestep + _READ_EPS_S):
            if self.noise_v > 0:
                self.rng.standard_normal()
            self.measurements += 1
            self.unread += 1
            start_s += period
            mid = start_s + period / 2
            mid_step = sched.step_after(max(0.0, mid - sched.now))
        end_s = start_s + period
        self._task = sched.after(max(0.0, mid - sched.now), lambda: self._measure(channel, end_s),
                                 name=self._names[channel])

    def output_voltage(self, index: int) -> float:
        """What sensor ``index`` drives on its output pin now (0 V unless it is powered)."""
        if index in self.dead or index != self.selected:
            return DEAD_SENSOR_V
        now = self.scheduler.now + _READ_EPS_S
        ready = [v for t, v in self._held if t <= now]
        return ready[-1] if ready else V_NO_RETURN     # before the first output: "unstable"

    # --- register face for psoc/psoc_apf.py (AMUX8_InputSelect + VCC pins, DELSIG11) -----
    def select(self, channel: int) -> None:
        channel = int(channel)
        if self._task is not None:
            self._task.cancel()
        self.selected = channel
        self.powered_at = self.scheduler.now
        self.measurements = 0
        self._held = []
        self._task = None
        if channel not in self.dead:
            self._schedule(channel, self.powered_at)

    def read(self) -> int:
        if self.selected is None:
            return adc_counts(DEAD_SENSOR_V)
        return adc_counts(self.output_voltage(self.selected))
