"""The reference Generalized Roundabout Policy of thesis §2.1 (Pallottino et al.), in its own plane.

This is the theory's setting, not the lab's: ideal unicycles ``x' = v cos th,
y' = v sin th, th' = w`` at constant speed ``v`` with ``|w| <= v/R_C``, an unbounded
obstacle-free plane in metres, and every vehicle knowing the exact disc centres of the
others. Each vehicle owns a reserved disc of radius ``R_C + R_s`` centred at
``(x + R_C sin th, y - R_C cos th)`` (:func:`rain_twin.core.units.reserved_disc_centre`) and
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
guard kernels and :data:`~rain_twin.psoc.psoc_grp.TRANSITIONS` are imported from
:mod:`rain_twin.psoc.psoc_grp` (they are array-generic), so the reference and the
PSoC port cannot drift apart. The reference differs where the theory differs from the
8-bit firmware, each point documented in docs/design/firmware.md, PSoC_GRP:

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

With ``obstacles`` (rectangles, :class:`Obstacle`) the reference runs §2.2's second
extension, "aggiunta di nuove guardie alla GRP" (Fig. 2.6-2.7): no new state; a
reserved disc within ``R_C + R_s`` (plus a step margin) of an obstacle sees a *virtual
agent* whose disc centre is ``2(R_C + R_s)`` from its own, on the far side of the
contact point, along the normal to the obstacle's edge there. The cone's max is then the
edge's tangent, and new guards (:data:`OBSTACLE_TRANSITIONS`) make the vehicle follow
the edge counter-clockwise in straight, regain a lost contact in roll2, and leave the
obstacle when phi enters the cone. docs/design/firmware.md (PSoC_GRP) lists each guard.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from rain_twin.core import units
from rain_twin.core.protocol import State
from rain_twin.psoc.psoc_grp import (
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
    * ``obstacle_margin = 2 v dt``: a disc whose centre is closer than ``R_C + R_s +
      obstacle_margin`` to an obstacle is in contact with it (§2.2's hypothesis 3: the
      sensors detect at the disc's border); an obstacle does not move, so one disc step
      is enough. Smaller values are refused.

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
    obstacle_margin: float | None = None

    def __post_init__(self) -> None:
        if self.v <= 0 or self.r_c <= 0 or self.r_s < 0 or self.dt <= 0:
            raise ValueError(f"GrpParams: v, r_c, dt must be > 0 and r_s >= 0, got {self}")
        if self.transition_passes < 1:
            raise ValueError("GrpParams: transition_passes must be >= 1")
        if self.touch_margin is not None and self.touch_margin < 4.0 * self.v * self.dt:
            raise ValueError(f"GrpParams: touch_margin {self.touch_margin} m < 4 v dt = "
                             f"{4.0 * self.v * self.dt} m breaks the safety rule")
        if self.obstacle_margin is not None and self.obstacle_margin < 2.0 * self.v * self.dt:
            raise ValueError(f"GrpParams: obstacle_margin {self.obstacle_margin} m < 2 v dt = "
                             f"{2.0 * self.v * self.dt} m breaks the safety rule")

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
    def obs_margin(self) -> float:
        return 2.0 * self.v * self.dt if self.obstacle_margin is None else self.obstacle_margin

    @property
    def obstacle_touch_distance(self) -> float:
        """Disc-centre-to-obstacle distance below which the disc is in contact (§2.2)."""
        return self.disc_radius + self.obs_margin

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
    obstacles: tuple = ()
    min_obstacle_distance: np.ndarray | None = None   # (B, N) disc centre to nearest obstacle
    obstacle_distance: np.ndarray | None = None       # (T, B, N, M)
    obstacle_contact: np.ndarray | None = None        # (T, B, N, M) a virtual agent exists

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
    obstacles: tuple = ()
    min_obstacle_distance: np.ndarray | None = None   # (N,) disc centre to nearest obstacle
    obstacle_distance: np.ndarray | None = None       # (T, N, M)
    obstacle_contact: np.ndarray | None = None        # (T, N, M) a virtual agent exists

    @property
    def overlap(self) -> float:
        return max(0.0, 2.0 * self.params.disc_radius - self.min_disc_distance)

    @property
    def all_arrived(self) -> bool:
        return bool(np.all(np.isfinite(self.arrival_time)))


# --- the vectorised guards ------------------------------------------------------------
def disc_centre(x, y, th, r_c: float = R_C_M):
    """:func:`rain_twin.core.units.reserved_disc_centre` on arrays: ``(x + R_C sin th, y - R_C cos th)``."""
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


def next_mode(mode: np.ndarray, g: GrpGuards, transitions=TRANSITIONS) -> np.ndarray:
    """One pass of the firmware's switch (:data:`TRANSITIONS`, or another table such as
    :data:`OBSTACLE_TRANSITIONS`) over arrays of modes."""
    new = mode.copy()
    for state, rules in transitions.items():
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


# --- §2.2: polygonal obstacles and their virtual agents ----------------------------------
@dataclass(frozen=True)
class Obstacle:
    """A rectangular static obstacle (§2.2 hypothesis 5: polygons; Fig. 2.8's are
    rectangles): centre ``(x, y)`` m, full ``size`` ``(w, h)`` m, ``yaw`` rad CCW."""

    center: tuple[float, float]
    size: tuple[float, float]
    yaw: float = 0.0

    def __post_init__(self) -> None:
        if not (self.size[0] > 0 and self.size[1] > 0):
            raise ValueError(f"Obstacle: size must be > 0, got {self.size}")

    def corners(self) -> np.ndarray:
        """The four vertices, counter-clockwise, (4, 2)."""
        hw, hh = self.size[0] / 2, self.size[1] / 2
        local = np.array([[-hw, -hh], [hw, -hh], [hw, hh], [-hw, hh]])
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return local @ np.array([[c, s], [-s, c]]) + np.asarray(self.center)


def obstacle_nearest(px, py, obstacles: tuple[Obstacle, ...]):
    """Nearest boundary point of each obstacle to points ``(px, py)`` (any shape S).

    Returns ``(qx, qy, dist)`` of shape ``S + (M,)``; ``dist`` is the Euclidean distance
    to the rectangle (0 inside it). The outward normal at the contact point is
    ``(p - q)/dist``: for a point facing an edge it is the edge's normal, facing a vertex
    the direction from the vertex.
    """
    px = np.asarray(px, dtype=float)[..., None]
    py = np.asarray(py, dtype=float)[..., None]
    ox = np.array([o.center[0] for o in obstacles])
    oy = np.array([o.center[1] for o in obstacles])
    hw = np.array([o.size[0] / 2 for o in obstacles])
    hh = np.array([o.size[1] / 2 for o in obstacles])
    c = np.cos([o.yaw for o in obstacles])
    s = np.sin([o.yaw for o in obstacles])
    lx = (px - ox) * c + (py - oy) * s          # into each obstacle's own axes
    ly = -(px - ox) * s + (py - oy) * c
    qlx, qly = np.clip(lx, -hw, hw), np.clip(ly, -hh, hh)
    qx = ox + qlx * c - qly * s
    qy = oy + qlx * s + qly * c
    return qx, qy, np.hypot(lx - qlx, ly - qly)


def virtual_agents(cx, cy, obstacles: tuple[Obstacle, ...], p: "GrpParams"):
    """The virtual agents of Fig. 2.7 as touchers, in :func:`_pairwise`'s form.

    An obstacle closer than ``p.obstacle_touch_distance`` to a disc centre ``c``
    projects a virtual agent whose disc centre is ``c + 2(R_C+R_s) n``, ``n`` the unit
    vector from ``c`` to the contact point: orthogonal to the edge's tangent there, on the
    far side of the obstacle. Returns ``touch, ux, uy, d`` of shape ``(..., M)``
    (``u`` from the virtual centre to ``c``, i.e. ``-n``; ``d = 2(R_C+R_s)``) and the
    obstacle distances.
    """
    qx, qy, dist = obstacle_nearest(cx, cy, obstacles)
    touch = dist < p.obstacle_touch_distance
    inv = 1.0 / np.where(dist > 0, dist, 1.0)
    ux = (cx[..., None] - qx) * inv
    uy = (cy[..., None] - qy) * inv
    d = np.where(dist > 0, 2.0 * p.disc_radius, 0.0)   # a centre inside: empty cone
    return touch, ux, uy, d, dist


@dataclass(frozen=True)
class ObstacleGuards(GrpGuards):
    """:class:`GrpGuards` plus what §2.2's new guards read: a contact with an obstacle
    (a virtual agent exists), a contact with another agent, and roll2's time-out tau
    (a ``2 pi`` turn since roll2 was entered, Fig. 2.4/2.6). ``contact_lost``: an obstacle
    contact at the last decision and none now; ``phi_free_when_lost``: phi inside the
    half-plane of that last contact."""

    obstacle_contact: Any = False
    agent_contact: Any = False
    roll2_timeout: Any = False
    contact_lost: Any = False
    phi_free_when_lost: Any = False

    @property
    def restore_contact(self) -> Any:
        """Restore a contact (§2.2: "se questo movimento gli fa perdere il contatto si
        ritenta il ripristino attraverso ... roll2"): in contact with an obstacle, or out
        of contact since the last decision, with no agent, and phi not in Theta^- of that
        contact (the goal lies behind the edge)."""
        blocked_now = self.obstacle_contact & (self.phi_in_cone == 0)
        blocked_lost = self.contact_lost & (self.phi_free_when_lost == 0)
        return (self.agent_contact == 0) & (blocked_now | blocked_lost)

    @property
    def follow(self) -> Any:
        """Follow the edge: in contact with an obstacle and with no agent, heading along
        the cone's max (the edge's tangent, counter-clockwise round the obstacle), and the
        goal not in the open cone Theta^- (the way to it is blocked), not at the goal."""
        return (self.obstacle_contact & (self.agent_contact == 0) & self.theta_eq_max
                & (self.phi_in_cone == 0) & (self.dist_null == 0))


# §2.2 "aggiunta di nuove guardie alla GRP" (Fig. 2.6), reconstructed from its text (the
# figure's automaton is not in the text we have; docs/design/firmware.md (PSoC_GRP) gives the
# reading of each sentence). Same four states, same rule format as TRANSITIONS:
# * hold -> straight also when following ("la guardia a destra dell'or": ThetaEqMax with
#   an obstacle contact and no agent contact);
# * hold -> roll only with an agent contact: roll rolls round another disc; against an
#   edge alone it would turn the disc into the obstacle;
# * straight stays while following, although theta != phi; when the tangent or the
#   contact is lost (the contact point turned round a corner, or the disc drifted off the
#   edge) and phi is still blocked by that contact, roll2 "tenta di ripristinare il
#   contatto"; otherwise the GRP's straight -> hold;
# * roll2 -> straight when following again; roll2 -> hold also on the time-out tau.
OBSTACLE_TRANSITIONS: dict[State, tuple[tuple[State, Callable[[Any], Any]], ...]] = {
    State.STRAIGHT: (
        (State.HOLD, lambda g: (g.theta_in_cone == 0) | g.dist_null),
        (State.ROLL2, lambda g: (g.theta_eq_phi == 0) & (g.follow == 0) & g.restore_contact),
        (State.HOLD, lambda g: (g.theta_eq_phi == 0) & (g.follow == 0)),
    ),
    State.HOLD: (
        (State.STRAIGHT, lambda g: g.theta_in_cone & g.theta_eq_phi & (g.dist_null == 0)),
        (State.STRAIGHT, lambda g: g.follow),
        (State.ROLL, lambda g: g.theta_eq_max & (g.theta_eq_phi == 0) & (g.dist_null == 0)
                               & g.agent_contact),
    ),
    State.ROLL: TRANSITIONS[State.ROLL],
    State.ROLL2: (
        (State.HOLD, lambda g: g.theta_eq_phi | g.dist_null | (g.theta_in_cone == 0)
                               | g.roll2_timeout),
        (State.STRAIGHT, lambda g: g.follow),
    ),
}


# --- the simulator ----------------------------------------------------------------------
def _params(dt: float | None, params: GrpParams | None) -> GrpParams:
    p = params if params is not None else GrpParams()
    return p if dt is None else replace(p, dt=dt)


def _as_obstacles(obstacles) -> tuple[Obstacle, ...]:
    out = tuple(obstacles or ())
    for o in out:
        if not isinstance(o, Obstacle):
            raise ValueError(f"obstacles must be policy.Obstacle, got {o!r}")
    return out


def simulate_batch(starts, goals, dt: float | None = None, t_max: float = 60.0,
                   rng: np.random.Generator | None = None, params: GrpParams | None = None,
                   record: bool = False, obstacles=()) -> BatchResult:
    """Run B independent worlds of N vehicles at once (``starts``, ``goals``: (B, N, 3)
    configurations ``x, y, theta`` in metres and radians); see :func:`simulate`.
    ``dt``, if given, overrides ``params.dt`` (default 0.01 s)."""
    p = _params(dt, params)
    obstacles = _as_obstacles(obstacles)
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
    if obstacles:
        # §2.2 hypothesis 4: start and final disc centres at least a disc radius from
        # every obstacle.
        for what, (px, py) in (("start", (cx, cy)), ("final", (gcx, gcy))):
            if np.any(obstacle_nearest(px, py, obstacles)[2] < p.disc_radius):
                raise ValueError(f"a {what} reserved disc overlaps an obstacle (§2.2 hypothesis 4)")
        vtouch, vux, vuy, vd, odist = virtual_agents(cx, cy, obstacles, p)
        min_obs = odist.min(axis=-1)                      # (B, N)
    transitions = OBSTACLE_TRANSITIONS if obstacles else TRANSITIONS

    mode = np.full((B, N), int(State.HOLD), dtype=np.int64)   # Control = HOLD at start
    arrival = np.full((B, N), np.nan)
    held_steps = np.zeros((B, N), dtype=np.int64)
    tau = np.zeros((B, N))                        # heading turned since roll2 was entered
    had_contact = np.zeros((B, N), bool)          # an obstacle contact at the last decision
    last_ux = np.zeros((B, N))                    # its normal (nearest contact), for
    last_uy = np.zeros((B, N))                    # "phi in Theta^-" once it is lost
    n_steps = round(t_max / p.dt)
    rec: dict[str, list] = {k: [] for k in ("t", "pose", "centre", "mode", "held", "dmin",
                                            "odist", "ocontact")}

    def _record(t, held, dmin_now):
        rec["t"].append(t)
        px, py = cx - p.r_c * np.sin(th), cy + p.r_c * np.cos(th)
        rec["pose"].append(np.stack([px, py, th], -1))
        rec["centre"].append(np.stack([cx, cy], -1))
        rec["mode"].append(mode.copy())
        rec["held"].append(held.copy())
        rec["dmin"].append(dmin_now)
        if obstacles:
            rec["odist"].append(odist.copy())
            rec["ocontact"].append(vtouch.copy())

    t = 0.0
    if record:
        _record(t, np.zeros((B, N), bool), min_dist.copy())
    for k in range(n_steps):
        # -- guards, from what the vehicles observe ---------------------------------------
        if noisy:
            ocx = cx + rng.normal(0.0, p.obs_pos_std, cx.shape)
            ocy = cy + rng.normal(0.0, p.obs_pos_std, cy.shape)
            oth = th + rng.normal(0.0, p.obs_heading_std, th.shape)
            if obstacles:
                gt, gux, guy, gd = _pairwise(ocx, ocy, p.touch_distance)
                gvt, gvux, gvuy, gvd, gdist = virtual_agents(ocx, ocy, obstacles, p)
        else:
            ocx, ocy, oth = cx, cy, th
            if obstacles:
                gt, gux, guy, gd = touch, ux, uy, d
                gvt, gvux, gvuy, gvd, gdist = vtouch, vux, vuy, vd, odist
        if obstacles:
            g0 = guards(ocx, ocy, oth, gcx, gcy, p,
                        np.concatenate([gt, gvt], -1), np.concatenate([gux, gvux], -1),
                        np.concatenate([guy, gvuy], -1), np.concatenate([gd, gvd], -1))
            o_contact = gvt.any(-1)
            lost = had_contact & ~o_contact
            g = ObstacleGuards(**{f.name: getattr(g0, f.name) for f in fields(g0)},
                               obstacle_contact=o_contact, agent_contact=gt.any(-1),
                               roll2_timeout=tau >= 2 * np.pi, contact_lost=lost,
                               phi_free_when_lost=g0.phi[0] * last_ux + g0.phi[1] * last_uy > 0)
            nearest = np.argmin(gdist, -1)[..., None]
            last_ux = np.where(o_contact, np.take_along_axis(gvux, nearest, -1)[..., 0], last_ux)
            last_uy = np.where(o_contact, np.take_along_axis(gvuy, nearest, -1)[..., 0], last_uy)
            had_contact = o_contact
        elif noisy:
            g = guards(ocx, ocy, oth, gcx, gcy, p)
        else:
            g = guards(cx, cy, th, gcx, gcy, p, touch, ux, uy, d)
        # -- transitions: chained at one instant, GOAL_REACHED sticks ----------------------
        goal = (mode == State.GOAL_REACHED) | g.dist_null
        was_roll2 = mode == State.ROLL2
        for _ in range(p.transition_passes):
            new = next_mode(mode, g, transitions)
            if np.array_equal(new, mode):
                break
            mode = new
        newly = goal & ~np.isfinite(arrival)
        arrival[newly] = t
        mode = np.where(goal, int(State.GOAL_REACHED), mode)
        if np.all(goal):
            break
        tau = np.where(was_roll2 & (mode == State.ROLL2), tau, 0.0)
        # -- the discrete-time safety rule (true centres) ---------------------------------
        kappa = _curvatures(mode, p)
        _, chord_dir, length = _disc_step(th, kappa, p)
        cdx, cdy = np.cos(chord_dir)[..., None], np.sin(chord_dir)[..., None]
        outward = cdx * ux + cdy * uy >= 0.0
        ok = np.all(~touch | outward, axis=-1)
        if obstacles:
            # a virtual agent does not move, and the distance to a convex obstacle is
            # convex, so a chord with chord . u >= 0 cannot bring the disc closer
            ok &= np.all(~vtouch | (cdx * vux + cdy * vuy >= 0.0), axis=-1)
        ok = (length == 0) | ok | (not p.safety_rule)
        kappa = np.where(ok, kappa, -1.0 / p.r_c)
        held_steps += ~ok
        # -- integrate (exact arcs) -------------------------------------------------------
        dth, chord_dir, length = _disc_step(th, kappa, p)
        cx = cx + length * np.cos(chord_dir)
        cy = cy + length * np.sin(chord_dir)
        th = np.mod(th + dth + np.pi, 2 * np.pi) - np.pi
        tau = tau + np.where(mode == State.ROLL2, np.abs(dth), 0.0)
        t = (k + 1) * p.dt
        touch, ux, uy, d = _pairwise(cx, cy, p.touch_distance)
        dmin_now = np.min(np.where(off, d, np.inf), axis=(-2, -1))
        min_dist = np.minimum(min_dist, dmin_now)
        if obstacles:
            vtouch, vux, vuy, vd, odist = virtual_agents(cx, cy, obstacles, p)
            min_obs = np.minimum(min_obs, odist.min(axis=-1))
        if record:
            _record(t, ~ok, dmin_now)

    out = BatchResult(params=p, t_end=t, min_disc_distance=np.asarray(min_dist, float),
                      arrival_time=arrival, held_steps=held_steps, obstacles=obstacles)
    if obstacles:
        out.min_obstacle_distance = min_obs
    if record:
        out.t = np.asarray(rec["t"])
        out.pose = np.asarray(rec["pose"])
        out.centre = np.asarray(rec["centre"])
        out.mode = np.asarray(rec["mode"])
        out.held = np.asarray(rec["held"])
        out.min_distance_t = np.asarray(rec["dmin"])
        if obstacles:
            out.obstacle_distance = np.asarray(rec["odist"])
            out.obstacle_contact = np.asarray(rec["ocontact"])
    return out


def simulate(starts, goals, dt: float | None = None, t_max: float = 60.0,
             rng: np.random.Generator | None = None, params: GrpParams | None = None,
             obstacles=()) -> SimResult:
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

    ``obstacles`` (:class:`Obstacle`) switch on §2.2's obstacle guards
    (:data:`OBSTACLE_TRANSITIONS`, virtual agents); the same argument keeps every disc
    centre at least ``R_C + R_s`` from every obstacle (``min_obstacle_distance``), so the
    vehicle's safety disc, which holds the chassis, never meets one.
    """
    starts = np.asarray(starts, dtype=float)[None]
    goals = np.asarray(goals, dtype=float)[None]
    b = simulate_batch(starts, goals, dt=dt, t_max=t_max, rng=rng, params=params, record=True,
                       obstacles=obstacles)
    out = SimResult(params=b.params, t=b.t, pose=b.pose[:, 0], centre=b.centre[:, 0],
                    mode=b.mode[:, 0], held=b.held[:, 0], min_distance_t=b.min_distance_t[:, 0],
                    min_disc_distance=float(b.min_disc_distance[0]),
                    arrival_time=b.arrival_time[0], held_steps=b.held_steps[0],
                    obstacles=b.obstacles)
    if b.obstacles:
        out.min_obstacle_distance = b.min_obstacle_distance[0]
        out.obstacle_distance = b.obstacle_distance[:, 0]
        out.obstacle_contact = b.obstacle_contact[:, 0]
    return out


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
