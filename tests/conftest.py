"""The suite's set-up: offscreen EGL for MuJoCo, and every test's tier as a marker.

EGL is set before anything imports MuJoCo (it fixes its GL backend at import time).

A test's tier (tests/README.md says what each holds) is, first match wins:

1. a tier mark of its own (``@pytest.mark.system`` on one test of a file in tests/unit/);
   ``@pytest.mark.slow`` counts as ``studies`` (the tier's older name: every study carries both);
2. :data:`PENDING`, for the files that cannot carry their own marks yet;
3. its folder: tests/unit/, tests/integration/, tests/system/, tests/fuzz/, tests/studies/.

A test that none of them places stops the collection, so that a new file goes into a folder.
This directory being a conftest's, pytest puts it on ``sys.path``: ``from fakes import ...``
works from every tier folder.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

TIERS = ("unit", "integration", "system", "fuzz", "studies")
STUDIES_ALIAS = "slow"
TESTS = Path(__file__).resolve().parent

# Files being changed on other branches while the suite was laid out by tier: they were moved
# whole (or, where a path inside them names their old place, left in tests/) and may not be
# edited here, so their tests' tiers are written down instead. Per file, relative to tests/:
# the file's tier (None: its folder's) and the tests that belong to another tier. Once a file
# is free, its entry becomes marks in the file (or the file is split) and moves out of here.
PENDING: dict[str, tuple[str | None, dict[str, str]]] = {
    "test_engine.py": ("integration", {
        "test_the_example_coac_runs_and_never_pushes_a_block": "system",      # the CLI in a subprocess
        "test_the_example_localisers_run": "system",                          # a vision run to arrival
        "test_bad_plugin_paths_get_one_line_and_exit_2": "system",            # the CLI in a subprocess
        "test_docs_api_shows_the_example_coac_as_it_is": "unit",
    }),
    "test_layers.py": ("unit", {}),
    "test_scenario.py": ("unit", {
        "test_apf_veto_is_a_policy_key_on_either_profile_and_reaches_the_coac": "integration",
        "test_the_scenarios_listing_names_each_profile": "integration",      # the CLI's main()
    }),
    "test_summary.py": ("unit", {
        "test_a_run_writes_the_summary_its_log_gives": "integration",        # a 20 s truth run
    }),
    "unit/test_analysis.py": (None, {
        "test_replay_of_a_cut_log_says_truncated_and_recovers_it": "integration",   # the CLI's main()
        "test_summary_json_is_the_replay_of_its_log": "system",              # gap_passage to arrival
    }),
    "unit/test_cameras.py": (None, {
        "test_a_lower_camera_is_calibrated_as_well_as_the_overhead": "integration",
        "test_adding_a_camera_changes_no_other_random_stream": "integration",
        "test_two_lower_cameras_recognise_more_than_one_at_2_m_and_the_run_still_arrives": "system",
        "test_each_camera_has_its_calibration_and_its_image_topic_in_the_run_folder": "system",
        "test_two_cameras_same_seed_same_run": "system",                      # vision mode
    }),
    "integration/test_faults.py": (None, {
        "test_fault_keys_are_validated": "unit",
        "test_gap_passage_with_30_percent_localisation_loss_reaches_the_goal_in_9_of_10_seeds": "system",
    }),
    "unit/test_sweep.py": (None, {
        "test_two_workers_give_the_same_runs_as_one": "system",             # twin runs in a worker pool
        "test_run_folders_keep_only_the_summary": "system",
        "test_csv_files_have_the_expected_columns": "system",
        "test_ray_backend_gives_the_same_runs_as_local": "system",
        "test_ctrl_c_stops_the_pool_and_writes_what_finished": "system",      # a subprocess, SIGINT
        "test_swept_keys_become_columns": "integration",                      # reference-GRP sweeps
        "test_a_big_sweep_says_its_size_and_needs_yes": "integration",
        "test_a_run_that_raises_is_a_failed_row": "integration",
        "test_reference_roundabout_has_no_overlaps": "integration",
        "test_reference_rows_do_not_depend_on_batching": "integration",
        "test_the_command_line": "integration",
    }),
}


def tier_of(item: pytest.Item) -> str:
    """The tier of one collected test (the rules of this module's docstring)."""
    own = {m.name for m in item.iter_markers() if m.name in TIERS}
    if item.get_closest_marker(STUDIES_ALIAS) is not None:
        own.add("studies")
    if len(own) > 1:
        raise pytest.UsageError(f"{item.nodeid}: marked with more than one tier: {', '.join(sorted(own))}")
    if own:
        return own.pop()
    where = Path(item.path).resolve().relative_to(TESTS)
    file_tier, by_test = PENDING.get(where.as_posix(), (None, {}))
    name = getattr(item, "originalname", item.name)
    if name in by_test:
        return by_test[name]
    if file_tier is not None:
        return file_tier
    if len(where.parts) > 1 and where.parts[0] in TIERS:
        return where.parts[0]
    raise pytest.UsageError(f"{item.nodeid}: not in a tier folder; put the file in tests/<tier>/, "
                            f"one of {', '.join(TIERS)} (tests/README.md)")


@pytest.hookimpl(tryfirst=True)      # before ``-m`` deselects by marker, so that it sees the tiers
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        tier = tier_of(item)
        item.add_marker(tier)
        if tier == "studies":
            item.add_marker(STUDIES_ALIAS)
