"""Each thesis figure's claim, on one seed in vision mode (benchmarks/validate.py runs five).

The claims and how they are measured are in rain_twin.analysis.validation; docs/results/validation.md has
the five-seed report. A scenario named after a thesis figure is a test of that figure.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from rain_twin.scenario import schema as scenario

from rain_twin.core import units

from rain_twin.analysis import validation as V
from rain_twin.analysis import read_log
from rain_twin.apps.run import run_scenario

pytestmark = pytest.mark.render


@pytest.fixture(scope="module")
def runs(vision_run):
    """The four figure scenarios in vision mode on conftest.VISION_SEED (run once per session)."""
    got = {}
    for name in ("gap_passage", "clean_run", "lost_localization", "two_agents_three_obstacles"):
        res = vision_run(name)
        got[name] = (read_log(res.mcap), res.summary)
    return got


def _failed(checks: list[V.Check]) -> list[str]:
    return [f"{c.claim}: {c.measured}" for c in checks if not c.passed]


def test_fig_6_1_gap_passage_finds_the_gap(runs):
    assert not _failed(V.fig_6_1(*runs["gap_passage"]))


def test_fig_6_3_clean_run_is_straighter_than_fig_6_1(runs):
    g, _ = runs["gap_passage"]
    assert not _failed(V.fig_6_3(*runs["clean_run"], V.straightness(g, 1)))


def test_fig_6_2_lost_localization_passes_over_its_goal_and_comes_back(runs):
    """Under the lab's timing Fig. 6.2's pass-turn-return happens on most seeds, not all
    (docs/results/validation.md): the shadow always cuts the recognitions, and where the manoeuvre does not
    happen the log names the thesis's reason (validation.fig_6_2_cause: the C's reverse runaway,
    the loop left open in the shadow, or a fix on the goal that stopped it there)."""
    c, _ = runs["clean_run"]
    checks = V.fig_6_2(*runs["lost_localization"], V.recognition_rate(c, 1))
    assert checks[0].passed, checks[0]
    failed = _failed(checks)
    assert not failed or V.fig_6_2_cause(*runs["lost_localization"]) is not None, failed


def test_fig_2_8_two_agents_round_the_obstacles_but_agent_1_does_not_slide(runs):
    """Fig. 2.8 on the firmware twin (COAC variant grp_obstacle), seed 1: both arrive without
    contact, discs apart, agent 0 goes round the cluster. Agent 1 sliding along an obstacle is
    NOT reproduced, and this pins it: the COAC's virtual agents come from five narrow beams read
    every 335 ms, and without the reference's sampled safety rule roll/roll2 creep into the
    toucher and hold swings out, so the robots weave 0.3-0.4 m off the blocks instead of
    following an edge (docs/design/firmware.md, the TMote side; the reference GRP does slide:
    tests/unit/test_policy.py). Seed 1 is one of the seeds where both arrive (2 of 5 in vision:
    docs/results/validation.md; why the others fail: the two tests below)."""
    checks = V.fig_2_8(*runs["two_agents_three_obstacles"])
    slide = [c for c in checks if "slides" in c.claim]
    assert not _failed([c for c in checks if c not in slide])
    assert not slide[0].passed, "agent 1 now slides along an obstacle: update docs/design/firmware.md and this test"


FIG28 = "two_agents_three_obstacles"


def _obstacle_distance(p: tuple[float, float], ob) -> float:
    from rain_twin.analysis import rect_rect_distance
    return rect_rect_distance((p[0], p[1], 0.0, 0.0, 0.0),
                              (ob.center[0], ob.center[1], ob.size[0], ob.size[1], math.radians(ob.yaw_deg)))


@pytest.mark.unit
def test_fig_2_8_layout_breaks_hypothesis_4_at_the_scenarios_margin():
    """Why the firmware twin can only arrive by luck on this layout: §2.2's hypothesis 4 (the
    start and final disc centres at least a disc radius from every obstacle edge) holds for the
    thesis's 25 cm disc but not for the disc the scenario's own ``touch_margin_cm = 40`` gives
    (PSoC_GRP's R_s becomes R_s + margin/2, the COAC counts an IR point within the same
    R_C + R_s + margin/2 = 45 cm as a virtual agent). All four discs are 0.28-0.35 m from a
    block: near its goal a robot always has the bar as a toucher and can only roll past the
    goal (docs/design/firmware.md, Alternative COACs). Moving the starts and goals out
    until all four are >= 0.5 m from the blocks does not fit the camera's view (measured, notes)."""
    sc = scenario.load(FIG28)
    thesis_radius = units.RESERVED_RADIUS_CM / 100
    reach = (units.RESERVED_RADIUS_CM + sc.touch_margin_cm / 2) / 100
    assert reach == pytest.approx(0.45)
    for rb in sc.robots:
        x, y, deg = rb.start
        discs = (units.reserved_disc_centre_world(x, y, math.radians(deg)),
                 units.reserved_disc_centre_world(rb.goal[0], rb.goal[1], 0.0))   # the goal heading is 0
        for cx, cy in discs:
            d = min(_obstacle_distance((float(cx), float(cy)), ob) for ob in sc.obstacles)
            assert thesis_radius <= d < reach, (rb.robot_id, d)


# What the firmware twin does on Fig. 2.8 in truth mode, seeds 1-10 (vision seeds 1-5 are in
# docs/results/validation.md): under the lab's timing both agents arrived on 8 of the 10 (measured
# 2026-12-24), and on 7 since the watchdog's hold (blind_hold_s; 2026-12-25: on seed 1 both robots
# leave the view under the bar and the watchdog halts them there, as before the hold; on seed 9
# robot 1 is held out of view; seed 2 a timeout); nothing touches, the discs stay apart.
# A robot that misses passed its goal just outside the COAC's 10 cm goal test with bar points as
# virtual agents and laps the cluster (timeout), or rolled under the bar beyond the camera's view,
# where the visual server cannot see it (lost). The test pins the band, one seed below the
# measured count because which seed of a chaotic pair misses can change with the machine: no
# contact ever, both arrive on at least 6 of the 10 seeds, and every miss is one of those two.
FIG28_TRUTH_SEEDS = range(1, 11)
FIG28_TRUTH_MIN_ALL_ARRIVE = 6


def test_fig_2_8_truth_mode_band(tmp_path):
    from rain_twin.analysis import state_at
    all_arrive = 0
    for seed in FIG28_TRUTH_SEEDS:
        res = run_scenario(replace(scenario.load(FIG28), seed=seed, localization="truth"), tmp_path / f"s{seed}",
                           render=False, progress=False)
        log, s = read_log(res.mcap), res.summary
        assert all(r["contact_s"] == 0 for r in s["robots"].values()), (seed, s["robots"])
        all_arrive += all(r["outcome"] == "arrived" for r in s["robots"].values())
        for rid in (1, 2):
            r = s["robots"][str(rid)]
            if r["outcome"] == "arrived":
                continue
            if r["outcome"] == "lost":                                # beyond the view, under the bar
                assert r["left_camera_view"] and not r["left_arena"], (seed, rid, r)
                continue
            assert r["outcome"] == "timeout" and r["first_within_s"] is None, (seed, rid, r["outcome"])
            tr, goal = log.poses[rid], r["goal"]
            d = np.hypot(tr.x - goal[0], tr.y - goal[1])
            i = int(np.argmin(d))
            assert 0.10 <= d[i] < 0.20, (seed, d[i])                 # just outside the goal test
            assert state_at(log.states(rid), tr.t[i])[0] in ("ROLL", "ROLL2", "HOLD")
            g = log.robot_series(rid, "grp/guards")
            k = int(np.searchsorted(g.t, tr.t[i])) - 1
            assert g.rows[k]["touchers"] >= 1                       # the bar, as virtual agents
    assert all_arrive >= FIG28_TRUTH_MIN_ALL_ARRIVE, all_arrive
