"""The suite's set-up: offscreen EGL for MuJoCo, and every test's tier as a marker.

EGL is set before anything imports MuJoCo (it fixes its GL backend at import time).

A test's tier (tests/README.md says what each holds) is, first match wins:

1. a tier mark of its own (``@pytest.mark.system`` on one test of a file in tests/unit/);
   ``@pytest.mark.slow`` counts as ``studies`` (the tier's older name: every study carries both);
2. its folder: tests/unit/, tests/integration/, tests/system/, tests/fuzz/, tests/studies/.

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


# --- vision runs shared by the tests that judge them ------------------------------------------
VISION_SEED = 1      # the seed test_figures and test_cameras judge Figs. 6.1-6.3 and 2.8 on


@pytest.fixture(scope="session")
def vision_run(tmp_path_factory, worker_id):
    """``vision_run(name)``: the built-in scenario ``name`` run once in vision mode on VISION_SEED,
    however many tests (and xdist workers) ask for it: a run is some 10-30 s of rendering and SIFT.
    Returns the run's RunResult (out_dir, mcap, summary). The workers share one folder under
    pytest's base temporary directory, and a file lock makes the first one to ask run it (the
    pattern of pytest-xdist's docs, "Making session-scoped fixtures execute only once")."""
    import json
    from dataclasses import replace

    from filelock import FileLock

    from rain_twin.apps.run import RunResult, run_scenario
    from rain_twin.scenario import schema

    base = tmp_path_factory.getbasetemp()
    root = (base.parent if worker_id != "master" else base) / "shared-vision-runs"
    root.mkdir(exist_ok=True)

    def get(name: str) -> RunResult:
        out = root / name
        with FileLock(str(root / f"{name}.lock")):
            if not (out / "summary.json").is_file():
                run_scenario(replace(schema.load(name), seed=VISION_SEED, localization="vision"), out,
                             render=False, progress=False)
        # every caller reads the summary back from the file, the first one too: the same types for all
        return RunResult(out, out / "run.mcap", json.loads((out / "summary.json").read_text()), False,
                         {"mcap": out / "run.mcap", "summary": out / "summary.json"})

    return get
