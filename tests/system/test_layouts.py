"""Layouts nobody tuned the twin for (tests/layouts/*.toml and seeded random ones), in truth mode.

Under the thesis profile (the firmware as printed) each robot's outcome word is the one
docs/design/layouts.md lists, with why, and so is every *visible push* (pushing a
static geom the IR beams see, rain_twin.analysis.beams): the thesis's APF has no veto and the
GP2D12 folds back on contact, so there the robot pushes and the summary says so. Under the
twin profile (which includes the COAC's APF veto) no robot keeps pushing on what its beams
see (no visible push over 1 s), on the family and on random layouts alike.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rain_twin.scenario import schema as scenario
from rain_twin.apps.run import run_layout

from rain_twin.analysis import validation as V
from rain_twin.analysis.beams import PUSH_LIMIT_S

# tests/layouts/, beside the tier folders (this file is tests/system/test_layouts.py)
LAYOUTS = sorted((Path(__file__).resolve().parents[1] / V.LAYOUT_DIR_NAME).glob("*.toml"))
VISION = {"shadow_over_goal"}
# Thesis profile, one robot: its outcome, and whether a visible push over 1 s happens
# (measured 2026-12-24 under the lab's timing; docs/design/layouts.md gives the reason for
# each). Several robots are judged on three seeds by a claim (MULTI), not by one seed's words:
# which robot of a jam ends where turns on timing and on the last bit of a float.
EXPECTED: dict[str, tuple[tuple[str, ...], bool]] = {
    "angled_gap": (("arrived",), True),
    "corridor": (("arrived",), False),
    "dead_front_sensor": (("pinned",), True),
    "goal_behind_block": (("pinned",), True),
    "goal_near_wall": (("arrived",), False),
    "lossy_radio": (("arrived",), True),
    "narrow_gap": (("arrived",), True),
    "offset_gap": (("pinned",), True),
    "shadow_over_goal": (("arrived",), False),
    "start_facing_away": (("arrived",), False),
    "u_trap": (("pinned",), True),
    "wide_gap": (("arrived",), False),
}
MULTI_SEEDS = 3           # the file's seed and the next two


def _eight_on_ring(runs) -> None:
    """Eight robots jammed on one ring for 45 s: none arrives, at least two end lost, nothing pushed."""
    for r in runs:
        words = list(r.outcomes.values())
        assert "arrived" not in words and words.count("lost") >= 2 and r.worst_visible_push_s <= PUSH_LIMIT_S, r


def _three_among_blocks(runs) -> None:
    """Three robots among blocks: none arrives, and on every seed one pushes a block it sees."""
    for r in runs:
        assert "arrived" not in r.outcomes.values() and r.worst_visible_push_s > PUSH_LIMIT_S, r


def _two_through_one_gap(runs) -> None:
    """Two robots for one 50 cm gap: never both through; face to face in it on most seeds."""
    assert all(list(r.outcomes.values()).count("arrived") <= 1 for r in runs), runs
    assert sum(set(r.outcomes.values()) <= {"halted_touching", "halted_clear"} for r in runs) >= 2, runs


MULTI = {"eight_on_ring": _eight_on_ring, "three_among_blocks": _three_among_blocks,
         "two_through_one_gap": _two_through_one_gap}
RANDOM_LAYOUTS = 6


@pytest.mark.unit
def test_every_layout_file_is_pinned():
    assert {p.stem for p in LAYOUTS} == set(EXPECTED) | set(MULTI)
    assert len(LAYOUTS) >= 12


@pytest.mark.parametrize("path", LAYOUTS, ids=[p.stem for p in LAYOUTS])
def test_thesis_profile_outcome_and_visible_pushes_are_the_listed_ones(path, tmp_path, request):
    if path.stem in VISION:
        request.applymarker(pytest.mark.render)
    sc = scenario.load(str(path))
    loc = "vision" if path.stem in VISION else "truth"
    if path.stem in MULTI:
        MULTI[path.stem]([run_layout(replace(sc, seed=sc.seed + k), tmp_path / f"s{k}", localization=loc)
                          for k in range(MULTI_SEEDS)])
        return
    r = run_layout(sc, tmp_path, localization=loc)
    words, pushes = EXPECTED[path.stem]
    got = tuple(r.outcomes[k] for k in sorted(r.outcomes))
    assert got == words, r
    assert (r.worst_visible_push_s > PUSH_LIMIT_S) == pushes, r.worst_push


@pytest.mark.parametrize("path", LAYOUTS, ids=[p.stem for p in LAYOUTS])
def test_twin_profile_has_no_visible_push(path, tmp_path):
    """The twin profile (its `apf_veto`: the COAC checks the APF's state against the IR bytes and
    halts a stalled robot, docs/design/firmware.md) never keeps pushing on what its beams see. Truth mode
    for all, the vision layout too: the veto reads IR bytes and the pose."""
    sc = scenario.load(str(path)).with_policy(profile="twin")
    assert sc.apf_veto
    r = run_layout(sc, tmp_path, localization="truth")
    assert r.worst_visible_push_s <= PUSH_LIMIT_S, (r.outcomes, r.worst_push)


@pytest.mark.parametrize("index", range(RANDOM_LAYOUTS))
def test_random_layout_under_the_twin_profile_has_no_visible_push(index, tmp_path):
    d = V.random_layout(np.random.default_rng(index), index)
    d["policy"] = {"profile": "twin"}
    r = run_layout(scenario.parse(d, d["name"]), tmp_path)
    assert r.worst_visible_push_s <= PUSH_LIMIT_S, (d, r.worst_push)
