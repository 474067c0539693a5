"""Tests of the reference GRP (thesis §2.1): geometry, shared guards, safety and liveness.

Outcomes asserted, with tolerances:

* no overlap: the smallest reserved-disc centre distance over all pairs and samples is
  at least ``2 (R_C + R_s) - OVERLAP_TOL`` (rounding only, see policy.simulate);
* arrival: every vehicle's disc centre reaches its final one within
  :func:`arrival_bound` seconds, ``15 s + 7.5 s * N``; the unhindered run takes
  ``2 r / v = 10 s`` on the 1.5 m circle plus up to ``2 pi R_C / v = 3.1 s`` of initial
  hold. Over 200 seeds per N the worst arrival seen was 17, 26, 33, 32, 37, 44, 58 s
  for N = 2..8 (docs/firmware-notes.md part 3).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from rain_twin import units
from rain_twin.firmware.psoc_grp import GrpGuards, PsocGrp, next_control, normalize_vett
from rain_twin.policy import (
    GrpParams,
    admissible_cone,
    disc_centre,
    guards,
    mode_curvature,
    next_mode,
    roundabout,
    simulate,
    simulate_batch,
)
from rain_twin.protocol import GrpStatus, State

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
