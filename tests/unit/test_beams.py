"""The visible-push metric's geometry (rain_twin.analysis.beams) and its run helper."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rain_twin.core import names
from rain_twin.analysis import true_runs
from rain_twin.analysis.beams import SEEN_RANGE_M, beams_see, ray_rect_distance, sensor_sites


def test_sensor_sites_are_the_five_of_the_model_facing_as_the_apf_assumes():
    sites = sensor_sites()
    assert [s.name for s in sites] == list(names.IR_SENSORS)
    # S1 right (-90), S2 front-right (-45), S3 front, S4 front-left (+45), S5 left (+90), robot frame
    assert [round(math.degrees(s.yaw)) for s in sites] == [-90, -45, 0, 45, 90]


def test_ray_rectangle_distance_hits_misses_and_starts_inside():
    box = (1.0, 0.0, 0.2, 0.4, 0.0)                       # faces at x = 0.9 and 1.1
    d = ray_rect_distance(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.5, 0.0]),
                          np.array([0.0, 0.0, 0.0]), box)
    assert d[0] == pytest.approx(0.9) and math.isinf(d[1]) and d[2] == 0.0
    # turned 90 deg, its 0.4 m length lies along y (y = -0.2..0.2): a ray up x = 1 from y = -1 meets it at 0.8
    assert ray_rect_distance(np.array([1.0]), np.array([-1.0]), np.array([math.pi / 2]),
                             (1.0, 0.0, 0.4, 0.2, math.pi / 2))[0] == pytest.approx(0.8)


@pytest.mark.parametrize("gap, seen", [(0.30, True), (SEEN_RANGE_M + 0.05, False)])
def test_a_wall_ahead_is_seen_by_the_front_beam_within_range(gap, seen):
    # the robot at the origin facing +x; S3 sits on the front face at x = 0.07
    wall = (0.07 + gap + 0.05, 0.0, 0.10, 2.0, 0.0)
    got, who = beams_see(0.0, 0.0, 0.0, wall)
    assert bool(got[0]) is seen
    assert ("ir_s3_front" in who[0]) is seen


def test_a_box_in_the_blind_wedge_between_s3_and_s4_is_not_seen():
    # a small box on the bearing +20 deg at 25 cm: between S3 (0) and S4 (+45) beams
    a = math.radians(20)
    box = (0.25 * math.cos(a), 0.25 * math.sin(a), 0.03, 0.03, 0.0)
    got, _ = beams_see(0.0, 0.0, 0.0, box)
    assert not got[0]


def test_true_runs():
    assert true_runs(np.array([0, 1, 1, 0, 1], bool)) == [(1, 2), (4, 4)]
    assert true_runs(np.ones(3, bool)) == [(0, 2)]
    assert true_runs(np.zeros(2, bool)) == []
