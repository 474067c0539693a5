"""Tests of the reference GRP (thesis §2.1): geometry, shared guards, safety and liveness.

Outcomes asserted, with tolerances:

* no overlap: the smallest reserved-disc centre distance over all pairs and samples is
  at least ``2 (R_C + R_s) - OVERLAP_TOL`` (rounding only, see policy.simulate);
* arrival: every vehicle's disc centre reaches its final one within
  :func:`arrival_bound` seconds, ``15 s + 7.5 s * N``; the unhindered run takes
  ``2 r / v = 10 s`` on the 1.5 m circle plus up to ``2 pi R_C / v = 3.1 s`` of initial
  hold. Over 200 seeds per N the worst arrival seen was 17, 26, 33, 32, 37, 44, 58 s
  for N = 2..8 (docs/design/firmware.md, PSoC_GRP).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from rain_twin.core import units
from rain_twin.psoc.psoc_grp import GrpGuards, PsocGrp, next_control, normalize_vett
from rain_twin.apps.policy import (
    GrpParams,
    Obstacle,
    admissible_cone,
    disc_centre,
    guards,
    mode_curvature,
    next_mode,
    obstacle_nearest,
    roundabout,
    simulate,
    simulate_batch,
    virtual_agents,
)
from rain_twin.core.protocol import GrpStatus, State

P = GrpParams()
TWO_R = 2 * P.disc_radius
OVERLAP_TOL = 1e-9            # metres
RADIUS = 1.5                  # roundabout circle, m (fits N = 8: starts 1.18 m apart)
SEEDS = range(20)


def arrival_bound(n: int) -> float:
    return 15.0 + 7.5 * n


# --- geometry and the theory's senses of turn ---------------------------------------------
def test_disc_centre_matches_units():
    rng = np.random.default_rng(0)
    for x, y, th in rng.uniform(-3, 3, (20, 3)):
        assert disc_centre(x, y, th, 0.15) == pytest.approx(units.reserved_disc_centre(x, y, th, 0.15))


def test_disc_is_on_the_negative_side_hold_turns_to_it_roll_away():
    """Heading +x: the disc centre is at -y (the side hold turns to, w < 0); roll and
    roll2 turn the other way, roll2 harder; |w| <= v/R_C in every mode."""
    assert disc_centre(0.0, 0.0, 0.0, P.r_c) == pytest.approx((0.0, -P.r_c))
    k = {s: mode_curvature(s) for s in (State.HOLD, State.STRAIGHT, State.ROLL, State.ROLL2)}
    assert k[State.HOLD] == pytest.approx(-1 / P.r_c) and k[State.STRAIGHT] == 0
    assert k[State.ROLL] == pytest.approx(1 / (P.r_c + P.r_s))
    assert k[State.ROLL2] == pytest.approx(1 / P.r_c)
    assert 0 < k[State.ROLL] < k[State.ROLL2]
    assert all(abs(v) <= 1 / P.r_c + 1e-12 for v in k.values())
    assert mode_curvature(State.GOAL_REACHED) is None and mode_curvature(State.HALT) is None


def test_hold_keeps_the_disc_centre_still():
    """A vehicle facing away from its goal holds: its disc centre does not move while it
    turns, then it goes straight and arrives."""
    starts = np.array([[0.0, 0.0, 0.0]])
    goals = np.array([[-2.0, 0.0, np.pi]])
    r = simulate(starts, goals, t_max=20)
    holding = r.mode[:, 0] == State.HOLD
    first_straight = np.argmax(r.mode[:, 0] == State.STRAIGHT)
    assert holding[: first_straight].all() and first_straight > 100
    assert np.abs(r.centre[:first_straight, 0] - r.centre[0, 0]).max() < 1e-12
    assert np.ptp(r.pose[:first_straight, 0, 2]) > 2.0          # it did turn
    assert r.all_arrived
    assert r.arrival_time[0] == pytest.approx(first_straight * P.dt + math.hypot(2.0, 0.3) / P.v, abs=0.1)


def test_single_vehicle_goes_straight_to_its_goal():
    r = simulate(np.array([[0.0, 0.0, 0.0]]), np.array([[3.0, 0.0, 0.0]]), t_max=20)
    assert r.all_arrived and r.arrival_time[0] == pytest.approx(3.0 / P.v, abs=0.05)
    assert set(np.unique(r.mode[:-1, 0])) <= {State.STRAIGHT, State.HOLD}


# --- the cone: the general construction equals ComputeCono / ComputeConoA2 --------------------
def _firmware_cone(c1, others):
    """The PSoC's MaxTheta/MinTheta for a STATUS with these disc centres (pixels)."""
    grp = PsocGrp()
    grp.on_write(GrpStatus(0, 0, 0, c1[0], c1[1], tuple(others)).encode())
    return grp.last_guards


def test_admissible_cone_equals_the_c_for_one_and_two_touchers():
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(300):
        c1 = (1000, 1000)
        k = rng.integers(1, 3)
        others = [tuple(int(v) for v in np.round(c1 + 150 * np.array([math.cos(a), math.sin(a)])))
                  for a in rng.uniform(0, 2 * np.pi, k)]
        g = _firmware_cone(c1, others)
        if g.num_touchers != k:
            continue
        pts = np.array([c1] + others, dtype=float)
        p = GrpParams(r_c=units.R_C_CM * units.PX_PER_CM, r_s=units.R_S_CM * units.PX_PER_CM, v=1.0, dt=1e-3)
        g2 = guards(pts[:, 0], pts[:, 1], np.zeros(len(pts)), pts[:, 0], pts[:, 1], p)
        vmax = (g2.max_theta[0][0], g2.max_theta[1][0])
        vmin = (g2.min_theta[0][0], g2.min_theta[1][0])
        if k == 2:
            a, b = (np.array(o, float) - c1 for o in others)
            if abs(a[0] * b[1] - a[1] * b[0]) < 1e-9:
                continue                                 # degenerate wedge: either bound is right
        assert vmax == pytest.approx(normalize_vett(g.max_theta), abs=1e-9)
        assert vmin == pytest.approx(normalize_vett(g.min_theta), abs=1e-9)
        checked += 1
    assert checked > 250


def test_admissible_cone_is_the_intersection_of_half_planes():
    """For up to five touchers, a direction w is in [min, max] iff w . u_j >= 0 for all j."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        k = int(rng.integers(1, 6))
        ang = rng.uniform(0, 2 * np.pi, k)
        ux, uy = np.cos(ang)[None, :], np.sin(ang)[None, :]
        touch = np.ones((1, k), bool)
        kind, vmax, vmin = admissible_cone(touch, ux, uy, np.ones((1, k)))
        for w in rng.uniform(0, 2 * np.pi, 20):
            wx, wy = math.cos(w), math.sin(w)
            inside = np.all(wx * ux + wy * uy >= 0)
            if kind[0] == 2:
                assert not inside
                continue
            between = (vmin[0][0] * wy - vmin[1][0] * wx >= -1e-12) and (wx * vmax[1][0] - wy * vmax[0][0] >= -1e-12)
            assert inside == between, (ang, w)


def test_surrounded_disc_has_an_empty_cone():
    ang = np.array([0, 2 * np.pi / 3, 4 * np.pi / 3])
    kind, _, _ = admissible_cone(np.ones((1, 3), bool), np.cos(ang)[None], np.sin(ang)[None], np.ones((1, 3)))
    assert kind[0] == 2


# --- the switch is the firmware's, vectorised --------------------------------------------------
def test_vectorised_switch_equals_the_firmware_switch():
    combos = list(itertools.product([False, True], repeat=4))
    states = [State.STRAIGHT, State.HOLD, State.ROLL, State.ROLL2, State.GOAL_REACHED]
    modes, cols = [], [[] for _ in range(4)]
    for s, c in itertools.product(states, combos):
        modes.append(int(s))
        for i, v in enumerate(c):
            cols[i].append(v)
    g = GrpGuards(*(np.array(c) for c in cols[:2]), np.array(cols[2]), np.zeros(len(modes), bool),
                  np.array(cols[3]))
    out = next_mode(np.array(modes), g)
    for i, m in enumerate(modes):
        gs = GrpGuards(cols[0][i], cols[1][i], cols[2][i], False, cols[3][i])
        assert out[i] == next_control(m, gs), (State(m), gs)


# --- safety and liveness ------------------------------------------------------------------------
@pytest.mark.parametrize("lateral", [0.0, 0.1, -0.1, -0.3, -0.6])
def test_head_on_encounter_resolves_without_overlap(lateral):
    """Two vehicles on (nearly) the same line in opposite directions. Their discs sit
    R_C to each one's right, so they pass ``|lateral + 2 R_C|`` apart: all cases touch."""
    starts = np.array([[-1.5, 0.0, 0.0], [1.5, lateral, np.pi]])
    goals = np.array([[1.5, 0.0, 0.0], [-1.5, lateral, np.pi]])
    r = simulate(starts, goals, t_max=40)
    assert r.min_disc_distance >= TWO_R - OVERLAP_TOL
    assert r.min_disc_distance < P.touch_distance               # they did meet
    assert r.all_arrived and np.all(r.arrival_time < 30.0), r.arrival_time
    # the robots' safety discs are inside the reserved ones
    d_robot = np.hypot(*(r.pose[:, 0, :2] - r.pose[:, 1, :2]).T).min()
    assert d_robot >= 2 * P.r_s


@pytest.mark.parametrize("n", range(2, 9))
def test_roundabout_no_overlap_and_everyone_arrives(n):
    starts, goals = zip(*(roundabout(n, RADIUS, seed) for seed in SEEDS))
    r = simulate_batch(np.array(starts), np.array(goals), t_max=arrival_bound(n) + 1)
    assert np.all(r.min_disc_distance >= TWO_R - OVERLAP_TOL), r.min_disc_distance.min()
    late = [(seed, np.nanmax(r.arrival_time[b])) for b, seed in enumerate(SEEDS)
            if not np.all(r.arrival_time[b] <= arrival_bound(n))]
    assert not late, late
    if n >= 3:
        assert np.any(r.min_disc_distance < P.touch_distance)    # the policy was exercised


def test_bare_automaton_overlaps_so_the_safety_test_can_fail():
    """Without the discrete-time safety rule the same automaton lets discs overlap."""
    starts, goals = zip(*(roundabout(8, RADIUS, seed) for seed in range(5)))
    r = simulate_batch(np.array(starts), np.array(goals), t_max=60,
                       params=GrpParams(safety_rule=False))
    assert np.any(r.min_disc_distance < TWO_R - 0.005)


def test_same_seed_same_run():
    a = simulate(*roundabout(4, RADIUS, 11), t_max=30)
    b = simulate(*roundabout(4, RADIUS, np.random.default_rng(11)), t_max=30)
    assert_array_equal(a.pose, b.pose)
    assert_array_equal(a.mode, b.mode)
    assert_array_equal(a.arrival_time, b.arrival_time)


def test_observation_noise_is_seeded_and_cannot_break_safety():
    p = GrpParams(obs_pos_std=0.005, obs_heading_std=0.01)
    s, g = roundabout(3, RADIUS, 2)
    a = simulate(s, g, t_max=20, params=p, rng=np.random.default_rng(5))
    b = simulate(s, g, t_max=20, params=p, rng=np.random.default_rng(5))
    assert_array_equal(a.pose, b.pose)
    assert a.min_disc_distance >= TWO_R - OVERLAP_TOL
    with pytest.raises(ValueError):
        simulate(s, g, params=p)


def test_roundabout_geometry():
    for n in (1, 2, 5, 8):
        s, g = roundabout(n, RADIUS, 4, pos_jitter=0.05, heading_jitter=0.3)
        assert s.shape == g.shape == (n, 3)
        np.testing.assert_allclose(np.hypot(g[:, 0], g[:, 1]), RADIUS)
        assert np.all(np.abs(np.hypot(s[:, 0], s[:, 1]) - RADIUS) <= 0.05 * math.sqrt(2) + 1e-12)
        # goal = antipode of the unperturbed start, heading through the centre
        np.testing.assert_allclose(np.cos(g[:, 2]), g[:, 0] / RADIUS, atol=1e-12)
        err = np.angle(np.exp(1j * (s[:, 2] - g[:, 2])))
        assert np.all(np.abs(err) <= 0.3 + 1e-12)


def test_input_validation():
    with pytest.raises(ValueError):
        simulate(np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]), np.zeros((2, 3)))   # discs overlap
    with pytest.raises(ValueError):
        simulate_batch(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError):
        GrpParams(touch_margin=0.001)
    with pytest.raises(ValueError):
        roundabout(0)


def test_dt_rescales_the_thresholds():
    p = GrpParams()
    q = GrpParams(dt=0.02)
    assert q.eq_phi_soglia == pytest.approx(2 * p.eq_phi_soglia)
    assert q.margin == pytest.approx(2 * p.margin)
    r = simulate(*roundabout(3, RADIUS, 0), dt=0.02, t_max=40)
    assert r.params.dt == 0.02 and r.min_disc_distance >= TWO_R - OVERLAP_TOL and r.all_arrived


# --- §2.2: the GRP with obstacle guards, Fig. 2.8 -------------------------------------------
# The layout (chosen; the thesis gives none, docs/design/firmware.md, PSoC_GRP): three rectangles
# forming one cluster whose gaps (0.16 m, 0.24 m) are narrower than a reserved disc (0.5 m),
# so no disc passes between them; agent 0 starts south-west and must reach the north-east,
# agent 1 starts south-east and must reach the north-west. Both start in hold (heading
# north and south, not at phi: Fig. 2.8(a)). Start and final disc centres are >= a disc
# radius from every block (§2.2 hypothesis 4).
FIG28_OBSTACLES = (
    Obstacle((0.00, 0.22), (0.60, 0.14)),     # the long north bar: agent 1 slides along it
    Obstacle((-0.20, -0.12), (0.16, 0.22)),
    Obstacle((0.22, -0.14), (0.20, 0.18)),
)
FIG28_STARTS = np.array([[-0.70, -0.30, np.pi / 2], [0.60, -0.55, -np.pi / 2]])
FIG28_GOALS = np.array([[0.60, 0.50, 0.0], [-0.60, 0.50, 0.0]])
FIG28_CLUSTER_CENTRE = (0.0, 0.02)
CHASSIS_RADIUS_M = math.hypot(0.14, 0.13) / 2      # 9.6 cm: the 14 x 13 cm chassis (§4.1)
OBSTACLE_TOL = 1e-9


def _fig28(seed: int | None = None):
    starts = FIG28_STARTS.copy()
    if seed is not None:           # a few cm and a few degrees off the nominal starts
        rng = np.random.default_rng(seed)
        starts[:, :2] += rng.uniform(-0.03, 0.03, (2, 2))
        starts[:, 2] += rng.uniform(-0.1, 0.1, 2)
    return simulate(starts, FIG28_GOALS, t_max=40.0, obstacles=FIG28_OBSTACLES)


def _segment_hits(p0, p1, obstacles, n=200) -> bool:
    s = np.linspace(0, 1, n)[:, None]
    pts = (1 - s) * np.asarray(p0) + s * np.asarray(p1)
    return bool(np.any(obstacle_nearest(pts[:, 0], pts[:, 1], obstacles)[2] == 0))


def _follow_length(r, i: int) -> np.ndarray:
    """Distance the disc of vehicle i travelled, per obstacle, while in contact with that
    obstacle alone (straight along the edge, with roll2 restoring a contact lost by a
    step's drift: the sampled sliding mode): sliding along its edge."""
    step = np.r_[0.0, np.hypot(*np.diff(r.centre[:, i], axis=0).T)]
    alone = r.obstacle_contact[:, i].sum(-1) == 1
    return np.array([step[alone & r.obstacle_contact[:, i, j]].sum()
                     for j in range(len(r.obstacles))])


def _winding(r, i: int, centre) -> float:
    """Angle (rad, CCW positive) the disc centre of vehicle i swept round ``centre``."""
    a = np.unwrap(np.arctan2(r.centre[:, i, 1] - centre[1], r.centre[:, i, 0] - centre[0]))
    return float(a[-1] - a[0])


def _assert_fig28(r):
    # both arrive, reserved discs never overlap
    assert r.all_arrived and np.all(r.arrival_time < 30.0), r.arrival_time
    assert r.min_disc_distance >= TWO_R - OVERLAP_TOL
    # no reserved disc enters an obstacle, so neither does a chassis
    assert np.all(r.min_obstacle_distance >= r.params.disc_radius - OBSTACLE_TOL)
    _, _, chassis = obstacle_nearest(r.pose[..., 0], r.pose[..., 1], r.obstacles)
    assert chassis.min() > CHASSIS_RADIUS_M
    # the straight way is blocked for both (Fig. 2.8(f)): they must use the guards
    for i in range(2):
        final = disc_centre(*FIG28_GOALS[i], r.params.r_c)
        assert _segment_hits(r.centre[0, i], final, r.obstacles)
    # agent 1 slides along one obstacle: >= 0.2 m along the north bar's edge, its disc at
    # the touching distance from it, mostly in straight
    slide = _follow_length(r, 1)
    assert slide[0] >= 0.2, slide
    on_bar = r.obstacle_contact[:, 1, 0]
    assert np.any(on_bar & (r.mode[:, 1] == State.STRAIGHT))
    d_bar = r.obstacle_distance[on_bar, 1, 0]
    assert d_bar.min() >= r.params.disc_radius - OBSTACLE_TOL
    assert d_bar.max() < r.params.obstacle_touch_distance
    # agent 0 goes round the obstacles, counter-clockwise (§2.2): its disc sweeps more than
    # half a turn round the cluster, touching at least two of the blocks on the way
    assert _winding(r, 0, FIG28_CLUSTER_CENTRE) > 0.9 * np.pi
    assert int(r.obstacle_contact[:, 0].any(0).sum()) >= 2


def test_fig28_two_agents_three_obstacles_reference():
    r = _fig28()
    _assert_fig28(r)
    # the agents meet (their discs touch, Fig. 2.8(b)-(c)) and resolve it
    assert r.min_disc_distance < r.params.touch_distance


@pytest.mark.parametrize("seed", range(8))
def test_fig28_holds_with_perturbed_starts(seed):
    _assert_fig28(_fig28(seed))


def test_virtual_agent_is_mirrored_across_the_edge():
    """Fig. 2.7: a disc at the touching distance above a horizontal edge sees a virtual agent
    2(R_C+R_s) below its centre; the cone's max is the edge's tangent, counter-clockwise
    round the obstacle (here -x, the obstacle below)."""
    box = (Obstacle((0.0, 0.0), (1.0, 0.2)),)
    c = np.array([[0.1]]), np.array([[0.1 + P.disc_radius + 0.001]])
    touch, ux, uy, d, dist = virtual_agents(c[0], c[1], box, P)
    assert touch[0, 0, 0] and dist[0, 0, 0] == pytest.approx(P.disc_radius + 0.001)
    assert (ux[0, 0, 0], uy[0, 0, 0]) == pytest.approx((0.0, 1.0))
    assert d[0, 0, 0] == pytest.approx(TWO_R)
    kind, vmax, vmin = admissible_cone(touch, ux, uy, d)
    assert kind[0, 0] == 1 and (vmax[0][0, 0], vmax[1][0, 0]) == pytest.approx((-1.0, 0.0))
    far = virtual_agents(c[0], c[1] + P.obs_margin, box, P)[0]
    assert not far[0, 0, 0]


def test_obstacle_guards_refuse_a_start_inside_an_obstacle_disc():
    with pytest.raises(ValueError, match="hypothesis 4"):
        simulate(np.array([[0.0, 0.3, 0.0]]), np.array([[2.0, 0.3, 0.0]]),
                 obstacles=(Obstacle((0.0, 0.0), (0.4, 0.2)),))
    with pytest.raises(ValueError, match="obstacle_margin"):
        GrpParams(obstacle_margin=0.001)


def test_obstacle_guards_bare_automaton_hits_the_obstacle():
    """Without the safety rule the same guards let a disc into a block: the obstacle
    clearance assertion above can fail."""
    r = simulate(FIG28_STARTS, FIG28_GOALS, t_max=40.0, obstacles=FIG28_OBSTACLES,
                 params=GrpParams(safety_rule=False))
    assert r.min_obstacle_distance.min() < P.disc_radius - 1e-4   # 0.9 mm in, >> OBSTACLE_TOL
