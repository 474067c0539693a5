"""The reference Generalized Roundabout Policy of thesis §2.1 (Pallottino et al.), in its own plane.

This is the theory's setting, not the lab's: ideal unicycles ``x' = v cos th,
y' = v sin th, th' = w`` at constant speed ``v`` with ``|w| <= v/R_C``, an unbounded
obstacle-free plane in metres, and every vehicle knowing the exact disc centres of the
others. Each vehicle owns a reserved disc of radius ``R_C + R_s`` centred at
``(x + R_C sin th, y - R_C cos th)`` (:func:`rain_twin.units.reserved_disc_centre`) and
runs the hybrid automaton of Fig. 2.4 with the four modes

============  =====================  =================================================
mode          curvature ``w/v``      what the reserved disc does
============  =====================  =================================================
hold          ``-1/R_C``             stays still; the vehicle circles its centre
straight      ``0``                  translates along the heading
roll          ``1/(R_C + R_s)``      turns away from the disc side, around a toucher
roll2         ``1/R_C``              turns harder, to regain a lost contact
============  =====================  =================================================

The guards and the automaton's switch are the firmware's own: the vector helpers, the
guard kernels and :data:`~rain_twin.firmware.psoc_grp.TRANSITIONS` are imported from
:mod:`rain_twin.firmware.psoc_grp` (they are array-generic), so the reference and the
PSoC port cannot drift apart. The reference differs where the theory differs from the
8-bit firmware, each point documented in docs/firmware-notes.md part 3:

* the admissible cone (eq. 2.2) is the intersection of the half-planes of *all*
  touching discs, not of at most two; for one or two touchers it equals
  ``ComputeCono``/``ComputeConoA2``;
* thresholds are scaled to the integration step instead of to a 10 Hz localisation;
* transitions at one instant are chained to a fixed point (hybrid-automaton semantics);
  the PSoC takes one per STATUS;
* **the discrete-time safety rule**: a vehicle whose mode would move its disc, over
  the step, along a chord outside the closed cone of its touchers holds for that step
  instead. This is the sampled form of the theory's "theta not in Theta^- => hold" and
  of the roll/hold sliding along a toucher (roll's curvature is tighter than the
  circle around a still toucher). With touching defined with a margin of two disc
  steps it makes reserved discs provably never overlap at the samples (see
  :func:`simulate`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from rain_twin import units
from rain_twin.firmware.psoc_grp import (
    TRANSITIONS,
    GrpGuards,
    normalize_vett,
    phi_in_cone_test,
    theta_eq_max_test,
    theta_eq_phi_test,
    theta_in_cone_test,
    vett_orto_ccw,
    vett_orto_cw,
)
from rain_twin.protocol import State

V_DEFAULT = units.CRUISE_SPEED_MPS      # 0.3 m/s (§6.1)
R_C_M = units.R_C_CM / 100.0            # 0.15 m (§6.1)
R_S_M = units.R_S_CM / 100.0            # 0.10 m (units.py)
FEASIBILITY_EPS = 1e-12                 # slack on unit-vector cross products in the cone bounds
MODE_STATES = (State.STRAIGHT, State.HOLD, State.ROLL, State.ROLL2, State.GOAL_REACHED)


def mode_curvature(state: int, r_c: float = R_C_M, r_s: float = R_S_M) -> float | None:
    """Curvature ``w/v`` of a GRP state (1/length, positive = the roll sense), or ``None``
    for GOAL_REACHED/HALT, where the lab robot stops (the reference GRP holds instead)."""
    if state == State.STRAIGHT:
        return 0.0
    if state == State.HOLD:
        return -1.0 / r_c
    if state == State.ROLL:
        return 1.0 / (r_c + r_s)
    if state == State.ROLL2:
        return 1.0 / r_c
    return None


@dataclass(frozen=True)
class GrpParams:
    """Geometry, speed, step and the thresholds of the reference GRP (SI units).

    Thresholds left ``None`` follow the step (so ``replace(params, dt=...)`` rescales
    them), in terms of the largest heading change per step ``step_turn = v dt / R_C``
    (hold and roll2 turn that fast):

    * ``soglia_theta_eq_phi = 1.5 step_turn`` (a sine): the approach side of theta = phi
      is wider than one step, so a turning heading cannot jump over it, and its first
      sample there lies on the self-correcting side;
    * ``theta_eq_phi_overshoot = 0.25 step_turn``: the C's literal 0.25 shrunk to the
      step, so a heading reaching phi from the roll side enters straight on that side too;
    * ``soglia_theta_max = 1.5 step_turn``, also used as SOGLIA_ZERO (equal, see psoc_grp);
    * ``touch_margin = 4 v dt``: discs closer than ``2(R_C+R_s) + touch_margin`` touch; a
      disc moves at most ``2 v dt`` per step (roll2), so two discs that do not touch
      cannot meet within one step. Smaller values are refused;
    * ``goal_tol = 2 v dt``: the disc centre has reached the final one (DistNull).

    ``obs_pos_std``/``obs_heading_std`` (default 0) add Gaussian noise, drawn from the
    ``rng`` given to :func:`simulate`, to what the *guards* see; the safety rule always
    uses the true centres, which the theory assumes known. ``safety_rule=False`` runs the
    bare automaton (to show what the rule is for: it is not safe).
    """

    v: float = V_DEFAULT
    r_c: float = R_C_M
    r_s: float = R_S_M
    dt: float = 0.01
    soglia_theta_eq_phi: float | None = None
    theta_eq_phi_overshoot: float | None = None
    soglia_theta_max: float | None = None
    touch_margin: float | None = None
    goal_tol: float | None = None
    transition_passes: int = 3
    safety_rule: bool = True
    obs_pos_std: float = 0.0
    obs_heading_std: float = 0.0

    def __post_init__(self) -> None:
        if self.v <= 0 or self.r_c <= 0 or self.r_s < 0 or self.dt <= 0:
            raise ValueError(f"GrpParams: v, r_c, dt must be > 0 and r_s >= 0, got {self}")
        if self.transition_passes < 1:
            raise ValueError("GrpParams: transition_passes must be >= 1")
        if self.touch_margin is not None and self.touch_margin < 4.0 * self.v * self.dt:
            raise ValueError(f"GrpParams: touch_margin {self.touch_margin} m < 4 v dt = "
                             f"{4.0 * self.v * self.dt} m breaks the safety rule")

    @property
    def step_turn(self) -> float:
        """Largest heading change in one step (hold, roll2), rad."""
        return self.v * self.dt / self.r_c

    @property
    def eq_phi_soglia(self) -> float:
        return 1.5 * self.step_turn if self.soglia_theta_eq_phi is None else self.soglia_theta_eq_phi

    @property
    def eq_phi_overshoot(self) -> float:
        return 0.25 * self.step_turn if self.theta_eq_phi_overshoot is None else self.theta_eq_phi_overshoot

    @property
    def eq_max_soglia(self) -> float:
        return 1.5 * self.step_turn if self.soglia_theta_max is None else self.soglia_theta_max

    @property
    def margin(self) -> float:
        return 4.0 * self.v * self.dt if self.touch_margin is None else self.touch_margin

    @property
    def goal_tolerance(self) -> float:
        return 2.0 * self.v * self.dt if self.goal_tol is None else self.goal_tol

    @property
    def disc_radius(self) -> float:
        return self.r_c + self.r_s

    @property
    def touch_distance(self) -> float:
        """Centre distance below which two discs count as touching."""
        return 2.0 * self.disc_radius + self.margin


@dataclass
class BatchResult:
    """Outcome of :func:`simulate_batch` over B independent worlds of N vehicles.

    ``min_disc_distance[b]`` is the smallest reserved-disc centre distance over all pairs
    and samples of world b (no overlap iff it is ``>= 2 (R_C + R_s)``);
    ``arrival_time[b, i]`` the first time vehicle i's disc centre was within ``goal_tol``
    of its final one (NaN if never). Trajectories are kept only with ``record=True``.
    """

    params: GrpParams
    t_end: float
    min_disc_distance: np.ndarray
    arrival_time: np.ndarray
    held_steps: np.ndarray
    t: np.ndarray | None = None
    pose: np.ndarray | None = None       # (T, B, N, 3): x, y, theta
    centre: np.ndarray | None = None     # (T, B, N, 2)
    mode: np.ndarray | None = None       # (T, B, N) State values of the automaton
    held: np.ndarray | None = None       # (T, B, N) the safety rule replaced the mode by hold
    min_distance_t: np.ndarray | None = None   # (T, B)

    @property
    def overlap(self) -> np.ndarray:
        """Deepest overlap of two reserved discs per world (0 if none), metres."""
        return np.maximum(0.0, 2.0 * self.params.disc_radius - self.min_disc_distance)

    @property
    def all_arrived(self) -> np.ndarray:
        return np.all(np.isfinite(self.arrival_time), axis=-1)


@dataclass
class SimResult:
    """Outcome of :func:`simulate` for one world (trajectories sampled every step)."""

    params: GrpParams
    t: np.ndarray            # (T,)
    pose: np.ndarray         # (T, N, 3)
    centre: np.ndarray       # (T, N, 2)
    mode: np.ndarray         # (T, N)
    held: np.ndarray         # (T, N)
    min_distance_t: np.ndarray   # (T,)
    min_disc_distance: float
    arrival_time: np.ndarray     # (N,)
    held_steps: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def overlap(self) -> float:
        return max(0.0, 2.0 * self.params.disc_radius - self.min_disc_distance)

    @property
    def all_arrived(self) -> bool:
        return bool(np.all(np.isfinite(self.arrival_time)))


# --- the vectorised guards ------------------------------------------------------------
def disc_centre(x, y, th, r_c: float = R_C_M):
    """:func:`rain_twin.units.reserved_disc_centre` on arrays: ``(x + R_C sin th, y - R_C cos th)``."""
    return x + r_c * np.sin(th), y - r_c * np.cos(th)


def _pairwise(cx: np.ndarray, cy: np.ndarray, touch_distance: float):
    """Touch mask and unit vectors ``u_ij = (c_i - c_j)/|.|`` over (B, N, N)."""
    dx = cx[..., :, None] - cx[..., None, :]
    dy = cy[..., :, None] - cy[..., None, :]
    d = np.hypot(dx, dy)
    n = cx.shape[-1]
    touch = (d < touch_distance) & ~np.eye(n, dtype=bool)
    inv = 1.0 / np.where(d > 0, d, 1.0)
    return touch, dx * inv, dy * inv, d


def admissible_cone(touch: np.ndarray, ux: np.ndarray, uy: np.ndarray, d: np.ndarray):
    """The cone Theta of eq. 2.2 from every toucher: ``{w : w . u_ij >= 0 for touching j}``.

    Returns ``(kind, vmax, vmin)``: kind 0 = whole circle (no toucher), 1 = proper cone,
    2 = empty; unit bounds. The max is ``VettOrtoCCW(u_j)`` of the toucher j from which
    all others lie counter-clockwise within half a turn, the min ``VettOrtoCW(u_k)`` of
    the one from which all lie clockwise: for one or two touchers exactly the C's
    ``ComputeCono``/``ComputeConoA2``.
    """
    cross = ux[..., :, None] * uy[..., None, :] - uy[..., :, None] * ux[..., None, :]
    others = touch[..., None, :]
    feas_max = touch & np.all(~others | (cross >= -FEASIBILITY_EPS), axis=-1)
    feas_min = touch & np.all(~others | (cross <= FEASIBILITY_EPS), axis=-1)
    jmax = np.argmax(feas_max, axis=-1)[..., None]
    jmin = np.argmax(feas_min, axis=-1)[..., None]
    u_max = (np.take_along_axis(ux, jmax, -1)[..., 0], np.take_along_axis(uy, jmax, -1)[..., 0])
    u_min = (np.take_along_axis(ux, jmin, -1)[..., 0], np.take_along_axis(uy, jmin, -1)[..., 0])
    coincident = np.any(touch & (d == 0), axis=-1)
    full = ~np.any(touch, axis=-1)
    proper = ~full & feas_max.any(-1) & feas_min.any(-1) & ~coincident
    kind = np.where(full, 0, np.where(proper, 1, 2))
    return kind, vett_orto_ccw(u_max), vett_orto_cw(u_min)


def guards(cx, cy, th, gcx, gcy, p: GrpParams, touch=None, ux=None, uy=None, d=None) -> GrpGuards:
    """The firmware's guards, vectorised over any leading shape, from disc centres and
    headings (plus the pairwise terms if already computed)."""
    if touch is None:
        touch, ux, uy, d = _pairwise(cx, cy, p.touch_distance)
    kind, vmax, vmin = admissible_cone(touch, ux, uy, d)
    full, proper = kind == 0, kind == 1
    theta = (np.cos(th), np.sin(th))
    phi = (gcx - cx, gcy - cy)
    dist = np.hypot(*phi)
    return GrpGuards(
        theta_in_cone=full | (proper & theta_in_cone_test(theta, vmax, vmin, p.eq_max_soglia)),
        theta_eq_phi=theta_eq_phi_test(normalize_vett(phi), theta, p.eq_phi_soglia,
                                       p.eq_phi_overshoot),
        theta_eq_max=proper & theta_eq_max_test(theta, vmax, p.eq_max_soglia),
        phi_in_cone=full | (proper & phi_in_cone_test(phi, vmax, vmin)),
        dist_null=dist < p.goal_tolerance,
        num_touchers=touch.sum(-1),
        max_theta=vmax,
        min_theta=vmin,
        theta=theta,
        phi=phi,
        dist_to_goal=dist,
    )


def next_mode(mode: np.ndarray, g: GrpGuards) -> np.ndarray:
    """One pass of the firmware's switch (:data:`TRANSITIONS`) over arrays of modes."""
    new = mode.copy()
    for state, rules in TRANSITIONS.items():
        target = np.full_like(mode, state)
        for to, predicate in reversed(rules):     # the first true rule wins
            target = np.where(predicate(g), to, target)
        new = np.where(mode == state, target, new)
    return new


def _curvatures(mode: np.ndarray, p: GrpParams) -> np.ndarray:
    hold = -1.0 / p.r_c
    kappa = np.full(mode.shape, hold)
    kappa[mode == State.STRAIGHT] = 0.0
    kappa[mode == State.ROLL] = 1.0 / (p.r_c + p.r_s)
    kappa[mode == State.ROLL2] = 1.0 / p.r_c
    return kappa


def _disc_step(th: np.ndarray, kappa: np.ndarray, p: GrpParams):
    """Exact displacement of the disc centre over one step at constant curvature.

    The centre moves at ``v (1 + R_C kappa)`` with the heading, so over the step it covers
    the chord of length ``2 rho sin(dth/2)``, ``rho = (1 + R_C kappa)/kappa``, in direction
    ``th + dth/2`` (``v dt`` along ``th`` when straight, nothing in hold).
    """
    dth = p.v * kappa * p.dt
    turning = kappa != 0
    safe_k = np.where(turning, kappa, 1.0)
    length = np.where(turning, 2.0 * (1.0 + p.r_c * kappa) / safe_k * np.sin(dth / 2), p.v * p.dt)
    length = np.where(kappa == -1.0 / p.r_c, 0.0, length)
    return dth, th + dth / 2, length


# --- the simulator ----------------------------------------------------------------------
def _params(dt: float | None, params: GrpParams | None) -> GrpParams:
    p = params if params is not None else GrpParams()
    return p if dt is None else replace(p, dt=dt)


def simulate_batch(starts, goals, dt: float | None = None, t_max: float = 60.0,
                   rng: np.random.Generator | None = None, params: GrpParams | None = None,
                   record: bool = False) -> BatchResult:
    """Run B independent worlds of N vehicles at once (``starts``, ``goals``: (B, N, 3)
    configurations ``x, y, theta`` in metres and radians); see :func:`simulate`.
    ``dt``, if given, overrides ``params.dt`` (default 0.01 s)."""
    p = _params(dt, params)
    starts = np.asarray(starts, dtype=float)
    goals = np.asarray(goals, dtype=float)
    if starts.ndim != 3 or starts.shape[-1] != 3 or goals.shape != starts.shape:
        raise ValueError(f"starts and goals must both be (B, N, 3), got {starts.shape} and {goals.shape}")
    noisy = p.obs_pos_std > 0 or p.obs_heading_std > 0
    if noisy and rng is None:
        raise ValueError("observation noise needs an rng (numpy Generator)")

    x, y, th = starts[..., 0], starts[..., 1], starts[..., 2].copy()
    cx, cy = disc_centre(x, y, th, p.r_c)
    gcx, gcy = disc_centre(goals[..., 0], goals[..., 1], goals[..., 2], p.r_c)
    B, N = x.shape
    two_r = 2.0 * p.disc_radius

    touch, ux, uy, d = _pairwise(cx, cy, p.touch_distance)
    off = ~np.eye(N, dtype=bool)
    if N > 1 and np.any(d[..., off] < two_r):
        raise ValueError("initial reserved discs overlap")
    min_dist = np.min(np.where(off, d, np.inf), axis=(-2, -1))   # inf for N == 1

    mode = np.full((B, N), int(State.HOLD), dtype=np.int64)   # Control = HOLD at start
    arrival = np.full((B, N), np.nan)
    held_steps = np.zeros((B, N), dtype=np.int64)
    n_steps = round(t_max / p.dt)
    rec: dict[str, list] = {k: [] for k in ("t", "pose", "centre", "mode", "held", "dmin")}

    def _record(t, held, dmin_now):
        rec["t"].append(t)
        px, py = cx - p.r_c * np.sin(th), cy + p.r_c * np.cos(th)
        rec["pose"].append(np.stack([px, py, th], -1))
        rec["centre"].append(np.stack([cx, cy], -1))
        rec["mode"].append(mode.copy())
        rec["held"].append(held.copy())
        rec["dmin"].append(dmin_now)

    t = 0.0
    if record:
        _record(t, np.zeros((B, N), bool), min_dist.copy())
    for k in range(n_steps):
        # -- guards, from what the vehicles observe ---------------------------------------
        if noisy:
            ocx = cx + rng.normal(0.0, p.obs_pos_std, cx.shape)
            ocy = cy + rng.normal(0.0, p.obs_pos_std, cy.shape)
            oth = th + rng.normal(0.0, p.obs_heading_std, th.shape)
            g = guards(ocx, ocy, oth, gcx, gcy, p)
        else:
            g = guards(cx, cy, th, gcx, gcy, p, touch, ux, uy, d)
        # -- transitions: chained at one instant, GOAL_REACHED sticks ----------------------
        goal = (mode == State.GOAL_REACHED) | g.dist_null
        for _ in range(p.transition_passes):
            new = next_mode(mode, g)
            if np.array_equal(new, mode):
                break
            mode = new
        newly = goal & ~np.isfinite(arrival)
        arrival[newly] = t
        mode = np.where(goal, int(State.GOAL_REACHED), mode)
        if np.all(goal):
            break
        # -- the discrete-time safety rule (true centres) ---------------------------------
        kappa = _curvatures(mode, p)
        _, chord_dir, length = _disc_step(th, kappa, p)
        cdx, cdy = np.cos(chord_dir)[..., None], np.sin(chord_dir)[..., None]
        outward = cdx * ux + cdy * uy >= 0.0
        ok = (length == 0) | np.all(~touch | outward, axis=-1) | (not p.safety_rule)
        kappa = np.where(ok, kappa, -1.0 / p.r_c)
        held_steps += ~ok
        # -- integrate (exact arcs) -------------------------------------------------------
        dth, chord_dir, length = _disc_step(th, kappa, p)
        cx = cx + length * np.cos(chord_dir)
        cy = cy + length * np.sin(chord_dir)
        th = np.mod(th + dth + np.pi, 2 * np.pi) - np.pi
        t = (k + 1) * p.dt
        touch, ux, uy, d = _pairwise(cx, cy, p.touch_distance)
        dmin_now = np.min(np.where(off, d, np.inf), axis=(-2, -1))
        min_dist = np.minimum(min_dist, dmin_now)
        if record:
            _record(t, ~ok, dmin_now)

    out = BatchResult(params=p, t_end=t, min_disc_distance=np.asarray(min_dist, float),
                      arrival_time=arrival, held_steps=held_steps)
    if record:
        out.t = np.asarray(rec["t"])
        out.pose = np.asarray(rec["pose"])
        out.centre = np.asarray(rec["centre"])
        out.mode = np.asarray(rec["mode"])
        out.held = np.asarray(rec["held"])
        out.min_distance_t = np.asarray(rec["dmin"])
    return out


def simulate(starts, goals, dt: float | None = None, t_max: float = 60.0,
             rng: np.random.Generator | None = None, params: GrpParams | None = None) -> SimResult:
    """Simulate the reference GRP for N vehicles from ``starts`` to ``goals`` ((N, 3) arrays
    of ``x, y, theta``: metres, radians CCW, the theory's frame).

    All vehicles start in hold (the C's ``Control = HOLD``), decide synchronously every
    ``dt`` from the state at the start of the step and then move along exact arcs. A
    vehicle whose disc centre is within ``goal_tol`` of its final disc centre is in
    GOAL_REACHED and holds for good (its disc stays, an obstacle for the others).

    Safety, at the samples: for a touching pair both chords point into their closed
    cones, so ``|c_i - c_j|^2`` cannot decrease over a step; a non-touching pair is at
    least ``2(R_C+R_s) + 4 v dt`` apart and each disc moves at most ``2 v dt``. Hence
    ``min_disc_distance >= 2 (R_C + R_s)`` up to rounding; between samples the arcs leave
    their chords by at most ``(2 v dt)^2 / (16 R_C)`` (15 micrometres at dt = 0.01 s).
    """
    starts = np.asarray(starts, dtype=float)[None]
    goals = np.asarray(goals, dtype=float)[None]
    b = simulate_batch(starts, goals, dt=dt, t_max=t_max, rng=rng, params=params, record=True)
    return SimResult(params=b.params, t=b.t, pose=b.pose[:, 0], centre=b.centre[:, 0],
                     mode=b.mode[:, 0], held=b.held[:, 0], min_distance_t=b.min_distance_t[:, 0],
                     min_disc_distance=float(b.min_disc_distance[0]),
                     arrival_time=b.arrival_time[0], held_steps=b.held_steps[0])


def roundabout(n: int, radius: float = 1.5, seed: int | np.random.Generator = 0,
               pos_jitter: float = 0.05, heading_jitter: float = 0.3):
    """N vehicles evenly on a circle of ``radius`` (m), each aimed at the centre, each going
    to the antipodal point with the same heading (the classic roundabout test of the GRP).

    The starts get a seeded random rotation of the whole set, uniform position offsets of
    up to ``pos_jitter`` m per axis and heading offsets of up to ``heading_jitter`` rad;
    the goals are the unperturbed antipodes. All randomness comes from
    ``np.random.default_rng(seed)`` (a Generator passed in is used as is).
    Returns ``(starts, goals)``, each (N, 3).
    """
    if n < 1:
        raise ValueError(f"roundabout: n must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    a = 2 * np.pi * np.arange(n) / n + rng.uniform(0, 2 * np.pi / n)
    heading = a + np.pi
    starts = np.stack([radius * np.cos(a), radius * np.sin(a), heading], -1)
    goals = np.stack([-radius * np.cos(a), -radius * np.sin(a), heading], -1)
    starts[:, :2] += rng.uniform(-pos_jitter, pos_jitter, (n, 2))
    starts[:, 2] += rng.uniform(-heading_jitter, heading_jitter, n)
    starts[:, 2] = np.mod(starts[:, 2] + np.pi, 2 * np.pi) - np.pi
    goals[:, 2] = np.mod(goals[:, 2] + np.pi, 2 * np.pi) - np.pi
    return starts, goals
