"""The outcome rules (rain_twin.analysis.rules), each on small synthetic inputs, both sides of its threshold.

:func:`outcome_word` is tested on :class:`EndOfRun` facts set by hand, one threshold at a
time just inside and just outside it (``math.nextafter``); the facts themselves
(:func:`end_of_run`, :func:`stopped_at_end`, :func:`shares_of_control`) and the per-record
counts (contact episodes, state shares, contact spans) on a few poses and records. The words
on whole synthetic logs, through the summary fold, are in tests/unit/test_analysis.py.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from rain_twin.analysis import rules
from rain_twin.analysis.intervals import ContactSpans, contact_intervals, contact_record
from rain_twin.analysis.reader import PoseTrack, Series
from rain_twin.analysis.rules import (
    APF_SHARE_MIN,
    CONTACT_EPISODE_GAP_S,
    GRIND_MIN_CONTACT_S,
    GRIND_MIN_EPISODES,
    GRP_SHARE_MIN,
    MOVING_MIN_M,
    OUTCOMES,
    PINNED_MAX_PATH_M,
    PINNED_MIN_S,
    PINNED_WINDOW_S,
    PROGRESS_MIN_M,
    STOPPED_SPEED_M_S,
    STOPPED_WINDOW_S,
    STOPPED_YAW_RATE_RAD_S,
    TOUCH_CLEARANCE_M,
    ContactEpisodes,
    EndOfRun,
    StateShares,
    end_contact,
    end_of_run,
    outcome_word,
    shares_of_control,
    stopped_at_end,
)
from rain_twin.core import names


def above(x: float) -> float:
    return math.nextafter(x, math.inf)


def below(x: float) -> float:
    return math.nextafter(x, -math.inf)


#: a robot none of whose rules holds: on its way, far from everything, moving
ON_ITS_WAY = EndOfRun(reached=False, lost=False, last_state="STRAIGHT", end_contact_s=0.0, progress_m=1.0,
                      grp_share=0.0, apf_share=0.0, moved_m=1.0, touched_in_window=False, end_path_m=0.5,
                      window_contact_s=0.0, window_episodes=0, end_clearance_m=0.3, touching_at_end=False)


def word(**facts) -> str:
    return outcome_word(dataclasses.replace(ON_ITS_WAY, **facts))


# --- the words, on facts ----------------------------------------------------------------------------
def test_nothing_holds_is_a_timeout():
    assert outcome_word(ON_ITS_WAY) == "timeout"


def test_arrived_and_lost_come_first():
    assert word(reached=True) == "arrived"
    assert word(reached=True, lost=True, last_state="HALT") == "arrived"
    assert word(lost=True) == "lost"
    assert word(lost=True, last_state="HALT", touching_at_end=True) == "lost"


def test_halted_touching_or_clear_by_the_end():
    assert word(last_state="HALT", touching_at_end=True) == "halted_touching"
    assert word(last_state="HALT", touching_at_end=False) == "halted_clear"
    # halted beats pinned: the firmware's own stop, whatever it rests on
    assert word(last_state="HALT", touching_at_end=False, end_contact_s=2.0, end_path_m=0.0) == "halted_clear"


def test_pinned_needs_more_than_pinned_min_s_of_contact_and_being_stuck():
    stuck = below(PINNED_MAX_PATH_M)
    assert word(end_contact_s=above(PINNED_MIN_S), end_path_m=stuck) == "pinned"
    assert word(end_contact_s=PINNED_MIN_S, end_path_m=stuck) == "timeout"          # "more than"
    assert word(end_contact_s=above(PINNED_MIN_S), end_path_m=PINNED_MAX_PATH_M) == "timeout"   # not stuck


def test_grinding_needs_episodes_or_contact_in_the_window_and_not_being_stuck():
    moving = PINNED_MAX_PATH_M
    assert word(window_episodes=GRIND_MIN_EPISODES, end_path_m=moving) == "grinding"
    assert word(window_episodes=GRIND_MIN_EPISODES - 1, end_path_m=moving) == "timeout"
    assert word(window_contact_s=GRIND_MIN_CONTACT_S, end_path_m=moving) == "grinding"
    assert word(window_contact_s=below(GRIND_MIN_CONTACT_S), end_path_m=moving) == "timeout"
    # stuck: never grinding (pinned and grinding exclude each other)
    assert word(window_episodes=GRIND_MIN_EPISODES, window_contact_s=5.0, end_path_m=below(PINNED_MAX_PATH_M)) \
        == "timeout"


def test_deadlock_needs_the_grp_in_charge_and_no_progress():
    assert word(progress_m=below(PROGRESS_MIN_M), grp_share=GRP_SHARE_MIN) == "deadlock"
    assert word(progress_m=PROGRESS_MIN_M, grp_share=GRP_SHARE_MIN) == "timeout"
    assert word(progress_m=below(PROGRESS_MIN_M), grp_share=below(GRP_SHARE_MIN)) == "timeout"
    # grinding comes first: a GRP-held robot rubbing a block
    assert word(progress_m=0.0, grp_share=1.0, window_episodes=GRIND_MIN_EPISODES) == "grinding"


def test_local_minimum_needs_the_apf_in_charge_no_progress_motion_and_no_touch():
    lm = dict(progress_m=below(PROGRESS_MIN_M), apf_share=APF_SHARE_MIN, moved_m=MOVING_MIN_M)
    assert word(**lm) == "local_minimum"
    assert word(**{**lm, "progress_m": PROGRESS_MIN_M}) == "timeout"
    assert word(**{**lm, "apf_share": below(APF_SHARE_MIN)}) == "timeout"
    assert word(**{**lm, "moved_m": below(MOVING_MIN_M)}) == "timeout"               # parked
    assert word(**lm, touched_in_window=True) == "timeout"
    assert word(**lm, grp_share=GRP_SHARE_MIN) == "deadlock"                         # deadlock first


def test_the_first_word_that_holds_in_the_order_of_outcomes():
    """A robot for which every rule holds; taking away each word's reason in turn gives the next word."""
    e = dataclasses.replace(ON_ITS_WAY, reached=True, lost=True, last_state="HALT", touching_at_end=True)
    got = [outcome_word(e)]
    for change in ({"reached": False}, {"lost": False}, {"touching_at_end": False}):
        e = dataclasses.replace(e, **change)
        got.append(outcome_word(e))
    e = dataclasses.replace(e, last_state="HOLD", end_contact_s=2.0, end_path_m=0.0, progress_m=0.0,
                            grp_share=1.0, apf_share=1.0, moved_m=1.0, touched_in_window=False)
    got.append(outcome_word(e))                                   # pinned
    e = dataclasses.replace(e, end_path_m=1.0, window_episodes=GRIND_MIN_EPISODES)
    got.append(outcome_word(e))                                   # grinding
    e = dataclasses.replace(e, window_episodes=0)
    got.append(outcome_word(e))                                   # deadlock
    e = dataclasses.replace(e, grp_share=0.0)
    got.append(outcome_word(e))                                   # local_minimum
    e = dataclasses.replace(e, apf_share=0.0)
    got.append(outcome_word(e))
    assert got == ["arrived", "lost", "halted_touching", "halted_clear", "pinned", "grinding", "deadlock",
                   "local_minimum", "timeout"]
    assert tuple(got) == OUTCOMES


# --- the facts, from a few poses and spans ----------------------------------------------------------
def track(t, x, y=None, th=None) -> PoseTrack:
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    return PoseTrack(t, x, np.zeros_like(x) if y is None else np.asarray(y, float),
                     np.zeros_like(x) if th is None else np.asarray(th, float))


def test_the_engine_s_thresholds_are_read_not_copied():
    from rain_twin.engine import task
    assert (rules.STOPPED_SPEED_M_S, rules.STOPPED_WINDOW_S, rules.STOPPED_YAW_RATE_RAD_S) == \
        (task.STOPPED_SPEED_M_S, task.STOPPED_WINDOW_S, task.STOPPED_YAW_RATE_RAD_S)
    assert "STOPPED_SPEED_M_S =" not in Path(rules.__file__).read_text()


@pytest.mark.parametrize("speed, yaw_rate, stopped", [
    (0.9 * STOPPED_SPEED_M_S, 0.0, True), (1.1 * STOPPED_SPEED_M_S, 0.0, False),
    (0.0, 0.9 * STOPPED_YAW_RATE_RAD_S, True), (0.0, 1.1 * STOPPED_YAW_RATE_RAD_S, False)])
def test_stopped_at_end_both_sides_of_its_speed_and_turn_rate(speed, yaw_rate, stopped):
    t = np.arange(0, 3.0 + 1e-9, 0.02)
    # fast until the window, then at ``speed`` and ``yaw_rate``: only the window's steps count
    moving = t < t[-1] - STOPPED_WINDOW_S - 0.1
    v = np.where(moving, 0.3, speed)
    w = np.where(moving, 2.0, yaw_rate)
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * 0.02)])
    th = np.concatenate([[0.0], np.cumsum(w[:-1] * 0.02)])
    assert stopped_at_end(track(t, x, th=th)) is stopped
    assert stopped_at_end(track([0.0], [0.0])) is False          # one pose cannot say


def test_end_path_and_moved_are_the_path_of_their_windows():
    # 0.02 m per 0.1 s step: 0.2 m/s; the run's last 10 s window from t0 = 5, the last 2 s from 13
    t = np.arange(0, 15.0 + 1e-9, 0.1)
    e = end_of_run(track(t, 0.2 * t), [], t0=5.0, t1=15.0, t_end=15.0, rects={}, **_rest())
    assert e.moved_m == pytest.approx(2.0) and e.end_path_m == pytest.approx(PINNED_WINDOW_S * 0.2)


def _rest(**kw):
    facts = dict(reached=False, lost=False, last_state="STRAIGHT", end_contact_s=0.0, progress_m=1.0,
                 grp_share=0.0, apf_share=0.0)
    facts.update(kw)
    return facts


@pytest.mark.parametrize("gap_m, touching", [(0.8 * TOUCH_CLEARANCE_M, True), (1.2 * TOUCH_CLEARANCE_M, False)])
def test_touching_at_the_end_within_touch_clearance_of_a_static_geom(gap_m, touching):
    # the chassis at the origin facing +x: its front face at x = CHASSIS_LENGTH_M / 2
    face = names.CHASSIS_LENGTH_M / 2
    block = {"block": (face + gap_m + 0.05, 0.0, 0.10, 0.20, 0.0)}
    e = end_of_run(track([0.0, 1.0], [0.0, 0.0]), [], 0.0, 1.0, 1.0, block, **_rest())
    assert e.end_clearance_m == pytest.approx(gap_m, abs=1e-12) and e.touching_at_end is touching
    assert end_of_run(track([0.0, 1.0], [0.0, 0.0]), [], 0.0, 1.0, 1.0, {}, **_rest()).end_clearance_m is None


@pytest.mark.parametrize("ends_before_end_s, touching", [(0.9 * CONTACT_EPISODE_GAP_S, True),
                                                         (1.1 * CONTACT_EPISODE_GAP_S, False)])
def test_touching_at_the_end_with_a_contact_still_on(ends_before_end_s, touching):
    spans = [(5.0, 10.0 - ends_before_end_s)]
    e = end_of_run(track([0.0, 10.0], [0.0, 0.0]), spans, 0.0, 10.0, 10.0, {}, **_rest())
    assert e.touching_at_end is touching and e.touched_in_window


@pytest.mark.parametrize("gap_s, episodes", [(0.9 * CONTACT_EPISODE_GAP_S, 1), (1.1 * CONTACT_EPISODE_GAP_S, 2)])
def test_window_episodes_join_spans_closer_than_the_episode_gap(gap_s, episodes):
    spans = [(2.0, 2.1), (2.1 + gap_s, 2.2 + gap_s), (0.5, 0.8)]       # the last one is before the window
    e = end_of_run(track([0.0, 10.0], [0.0, 1.0]), sorted(spans), 1.0, 10.0, 10.0, {}, **_rest())
    assert e.window_episodes == episodes
    assert e.window_contact_s == pytest.approx(0.2)


def test_window_contact_is_clipped_to_the_window():
    e = end_of_run(track([0.0, 10.0], [0.0, 1.0]), [(0.5, 1.5), (9.5, 10.0)], 1.0, 10.0, 10.0, {}, **_rest())
    assert e.window_contact_s == pytest.approx(0.5 + 0.5) and e.window_episodes == 2


def test_end_contact_is_the_contact_of_the_last_pinned_window():
    t_end = 20.0
    assert end_contact([(0.0, 5.0), (t_end - 3.0, t_end - 1.5), (t_end - 0.5, t_end)], t_end) == pytest.approx(1.0)
    assert end_contact([(0.0, 5.0)], t_end) == 0.0
    assert end_contact([], t_end) == 0          # no contact at all: summary.json has written 0


def test_shares_of_control_the_grp_with_a_touching_neighbour_else_the_apf():
    t = np.array([0.0, 2.0, 4.0, 6.0])
    states = [("HOLD", "HOLD", "STRAIGHT"),        # the GRP's HOLD, a neighbour in touch: the GRP
              ("HOLD", "HOLD", "HOLD"),            # no neighbour in touch: the APF's HOLD
              ("ROLL", "ROLL", "STRAIGHT"),        # GRP's ROLL, no neighbour, not the APF's: nobody
              ("STRAIGHT", None, "STRAIGHT")]      # the APF, to the end
    grp, apf = shares_of_control(t, states, [True, False, False, False], 1.0, 9.0)
    assert grp == pytest.approx(1.0 / 8) and apf == pytest.approx((2.0 + 3.0) / 8)


# --- the counts kept record by record ------------------------------------------------------------------
@pytest.mark.parametrize("gap_s, count", [(0.9 * CONTACT_EPISODE_GAP_S, 1), (1.1 * CONTACT_EPISODE_GAP_S, 2)])
def test_a_contact_episode_ends_when_its_records_are_further_apart_than_the_gap(gap_s, count):
    ep = ContactEpisodes()
    for t in (1.0, 1.0 + gap_s):
        ep.feed(t, "block", True)
    assert ep.counts == {"block": count}
    ep.feed(3.0, "block", False)                 # a release, then a touch at once: a new episode
    ep.feed(3.01, "block", True)
    assert ep.counts == {"block": count + 1}


def test_contact_records_of_the_floor_and_the_robot_itself_count_for_nothing():
    own = names.robot_prefix(1) + "/"
    assert contact_record({"other": names.FLOOR_GEOM, "force_n": 3.0}, own) is None
    assert contact_record({"other": own + "wheel_left_geom", "force_n": 3.0}, own) is None
    assert contact_record({"other": "rain2/chassis_collision", "force_n": 3.0}, own) == \
        ("rain2/chassis_collision", True)
    assert contact_record({"other": "box", "force_n": 0.0}, own) == ("box", False)


@pytest.mark.parametrize("relog_s, spans", [(0.25, [(1.0, 1.5)]), (0.27, [(1.0, 1.01), (1.27, 1.5)])])
def test_a_contact_continues_if_re_logged_within_repeat_and_period(relog_s, spans):
    """Re-logged within repeat + period (0.26 s at the runner's 10 ms / 0.25 s), one contact to its
    release; later, the first ended one period after its record."""
    s = Series(np.array([1.0, 1.0 + relog_s, 1.5]),
               [{"other": "box", "force_n": 2.0}, {"other": "box", "force_n": 2.0}, {"other": "box", "force_n": 0.0}])
    assert np.allclose(contact_intervals(s, 1, 10.0, 0.01, 0.25), spans)


@pytest.mark.parametrize("last_s, end", [(9.75, 10.0), (9.7, 9.71)])
def test_a_contact_open_at_the_end_lasts_to_it_if_re_logged_in_time(last_s, end):
    s = Series(np.array([9.5, last_s]), [{"other": "box", "force_n": 2.0}] * 2)
    assert np.allclose(contact_intervals(s, 1, 10.0, 0.01, 0.25), [(9.5, end)])


def test_contact_spans_lapse_closes_what_no_later_record_can_continue():
    closed = []
    cs = ContactSpans(0.01, 0.25, on_close=lambda other, a, b: closed.append((other, a, b)))
    cs.feed(1.0, "box", True)
    cs.lapse(1.26)
    assert not closed and "box" in cs.open
    cs.lapse(1.27)
    assert closed == [("box", 1.0, 1.01)] and not cs.open


def test_state_shares_a_step_function_to_the_end():
    sh = StateShares()
    for t, name in ((0.0, "STRAIGHT"), (1.0, "HOLD"), (2.5, "ROLL"), (3.0, "GOAL_REACHED")):
        sh.feed(t, name)
    assert sh.result(4.0) == pytest.approx({"STRAIGHT": 0.25, "HOLD": 0.375, "ROLL": 0.125, "GOAL_REACHED": 0.25})
    assert sh.result(4.0) == sh.result(4.0)          # reading it changes nothing
    one = StateShares()
    one.feed(2.0, "HALT")
    assert one.result(2.0) == {"HALT": 1.0} and StateShares().result(5.0) == {}
